"""``microrig replay`` on a recording of ``microrig run`` (the simulated rig with a goal):
identical within tolerance; a tampered copy is reported; unusable input exits 2."""

from __future__ import annotations

import json

from mcap import records
from mcap.writer import Writer

from daemon.cli.main import main
from daemon.recording.reader import iter_messages, iter_records
from daemon.recording.recorder import STATE_TOPIC


def test_replay_of_a_simulated_run(tmp_path, capsys):
    rec = tmp_path / "run.mcap"
    assert main(["run", "--duration", "1.5", "--record", str(rec), "--no-telemetry",
                 "--goal", "1500 0 1500 um", "--json"]) == 0
    capsys.readouterr()
    assert main(["replay", str(rec), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["states"] > 20
    assert report["checks"]["control"]["compared"] > 0 and report["checks"]["control"]["differing"] == 0

    # Change one recorded force: replay names that cycle and exits 1.
    running = [m.json() for m in iter_messages(rec, {STATE_TOPIC}) if m.json()["mode"] == "running"]
    victim = running[len(running) // 2]["cycle"]
    tampered = tmp_path / "tampered.mcap"
    copy_with(rec, tampered, victim)
    assert main(["replay", str(tampered)]) == 1
    text = capsys.readouterr().out
    assert f"DIFF cycle {victim} " in text and "control: u_a" in text and "DIFFERENCES FOUND" in text


def test_unusable_input(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a recording")
    assert main(["replay", str(junk)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def copy_with(src, dst, victim: int) -> None:
    """Copy a recording record by record, adding 1 um/s to u_a[0] of cycle ``victim``."""
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start()
        schemas, channels = {}, {}
        for r in iter_records(src):
            if isinstance(r, records.Schema):
                schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, records.Channel):
                channels[r.id] = w.register_channel(r.topic, r.message_encoding, schemas[r.schema_id])
            elif isinstance(r, records.Metadata):
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, records.Message):
                data = r.data
                body = json.loads(data)
                if body.get("cycle") == victim and "forces" in body:
                    body["forces"]["u_a"][0] += 1e-6
                    data = json.dumps(body).encode()
                w.add_message(channels[r.channel_id], r.log_time, data, r.publish_time)
        w.finish()


def test_replay_tolerances_take_units() -> None:
    import math

    from daemon.cli.main import build_parser

    args = build_parser().parse_args(
        ["replay", "x.mcap", "--distance-tolerance", "2 nm", "--pose-tolerance", "3 um", "--axis-tolerance",
         "0.5"]
    )
    assert math.isclose(args.distance_tolerance, 2e-9) and math.isclose(args.pose_tolerance, 3e-6)
    assert math.isclose(args.axis_tolerance, math.radians(0.5))  # a bare number stays degrees here
