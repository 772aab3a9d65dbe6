"""``microrig replay`` on a recording of the rendered simulated rig: daemon.vision re-measures
the recorded frames and agrees with the recorded poses; a tampered pose is reported; the
config and calibration come from the copy stored in the recording, not from the files."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

from mcap import records
from mcap.writer import Writer

from daemon.cli.main import main
from daemon.cli.provenance import METADATA_NAME
from daemon.recording.reader import iter_messages, iter_records
from daemon.recording.recorder import STATE_TOPIC

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "daemon" / "default_config.toml"
CALIBRATION = DEFAULT_CONFIG.with_name("sim_calibration.toml")


def rendered_config(tmp_path: Path) -> Path:
    """The default rig with rendered cameras, frames recorded losslessly (PNG: replay must then
    re-measure the recorded poses to 1 um and 0.01 deg) at 5 Hz, its calibration a copy."""
    shutil.copy(CALIBRATION, tmp_path / "calibration.toml")
    text = DEFAULT_CONFIG.read_text(encoding="utf-8")
    text = re.sub(r'(?m)^cameras = "\w+".*$', 'cameras = "rendered"', text)
    text = re.sub(r'(?m)^image_rate = ".*"$', 'image_rate = "5 Hz"', text)
    text = re.sub(r'(?m)^image_format = ".*"$', 'image_format = "png"', text)
    text = text.replace('calibration = "sim_calibration.toml"', 'calibration = "calibration.toml"')
    path = tmp_path / "rendered.toml"
    path.write_text(text, encoding="utf-8")
    return path


def copy_recording(src: Path, dst: Path, edit=None, drop_metadata: str | None = None) -> None:
    """Copy record by record; ``edit(topic, json) -> json | None`` may change a message."""
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start()
        schemas, channels, topics = {}, {}, {}
        for r in iter_records(src):
            if isinstance(r, records.Schema):
                schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, records.Channel):
                channels[r.id] = w.register_channel(r.topic, r.message_encoding, schemas[r.schema_id])
                topics[r.id] = r.topic
            elif isinstance(r, records.Metadata) and r.name != drop_metadata:
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, records.Message):
                data = r.data
                if edit is not None and topics[r.channel_id] == STATE_TOPIC:
                    changed = edit(json.loads(data))
                    if changed is not None:
                        data = json.dumps(changed).encode()
                w.add_message(channels[r.channel_id], r.log_time, data, r.publish_time)
        w.finish()


def test_replay_re_runs_vision_on_a_rendered_recording(tmp_path, capsys):
    config = rendered_config(tmp_path)
    rec = tmp_path / "run.mcap"
    res = subprocess.run(
        [sys.executable, "-m", "daemon", "run", "--config", str(config), "--no-telemetry",
         "--duration", "5", "--goal", "-1319 -1314 1400 um", "--record", str(rec), "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    running = [m for m in iter_messages(rec, {STATE_TOPIC}) if m.json()["mode"] == "running"]
    events = json.loads(res.stdout)["recent_events"]
    assert running, f"the rig never ran (nothing for replay to step): {events}"
    # The files change after the run: replay must use the copies stored in the recording.
    (tmp_path / "calibration.toml").write_text("not a calibration", encoding="utf-8")
    config.write_text("not a config", encoding="utf-8")

    assert main(["replay", str(rec), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"], report["differences"]
    assert any("as recorded" in n for n in report["notes"])
    assert report["vision_sets"] >= 3
    for body in ("a", "b"):
        base, axis = report["checks"][f"vision {body} base"], report["checks"][f"vision {body} axis"]
        assert base["compared"] == axis["compared"] == report["vision_sets"]
        assert base["max_error"] <= 1e-6 and axis["max_error"] <= 1.745e-4
    assert report["checks"]["control"]["compared"] > 0

    # Move b's recorded pose by 5 um in one state re-measured from its frames: exit 1, named.
    states = [m.json() for m in iter_messages(rec, {STATE_TOPIC}) if m.json().get("frames")]
    frame_ids = {(c, i) for m in iter_messages(rec) if m.topic.startswith("/camera/")
                 for c, i in [(m.topic.split("/")[2], m.json()["microrig"]["frame_id"])]}  # fmt: skip
    victim = next(s["cycle"] for s in states[len(states) // 2:]
                  if all((c, i) in frame_ids for c, i in s["frames"].items()))  # fmt: skip

    def shift(state):
        if state["cycle"] != victim:
            return None
        for pose in (state["bodies"]["b"], state["bodies"]["b"]["cylinders"][0]):
            pose["base_m"][0] += 5e-6
        return state

    tampered = tmp_path / "tampered.mcap"
    copy_recording(rec, tampered, shift)
    assert main(["replay", str(tampered), "--no-control"]) == 1
    text = capsys.readouterr().out
    assert f"DIFF cycle {victim} " in text and "vision b base" in text and "DIFFERENCES FOUND" in text
    # A looser pose tolerance accepts it (the moved pose's separations still differ).
    assert main(["replay", str(tampered), "--no-control", "--pose-tolerance", "1e-5", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["checks"]["vision b base"]["differing"] == 0
    assert report["checks"]["vision b base"]["max_error"] >= 4e-6
    assert {d["check"] for d in report["differences"]} == {"geometry"}


def test_old_recordings_fall_back_to_the_config_path(tmp_path, capsys):
    rec = tmp_path / "run.mcap"
    assert main(["run", "--duration", "0.3", "--record", str(rec), "--no-telemetry", "--json"]) == 0
    capsys.readouterr()
    old = tmp_path / "old.mcap"
    copy_recording(rec, old, drop_metadata=METADATA_NAME)
    assert main(["replay", str(old)]) == 0
    assert "predates stored configs" in capsys.readouterr().out
