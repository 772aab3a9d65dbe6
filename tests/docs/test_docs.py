"""The documentation: the site builds strictly (warnings and broken links fail), the generated
reference covers every command, flag, config key, telemetry key, recording channel and message
of the code, and no page names a flag, command or config key that does not exist."""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def _load_generator():
    spec = importlib.util.spec_from_file_location("gen_reference", DOCS / "gen_reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


gen = _load_generator()


def _mkdocs(project: Path, site: Path) -> subprocess.CompletedProcess[str]:
    if importlib.util.find_spec("mkdocs") is None or importlib.util.find_spec("material") is None:
        pytest.fail("mkdocs and mkdocs-material are not installed: pip install -e '.[docs]'")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    return subprocess.run(
        # -P: the project's directory is not put on sys.path, so a copied tree's daemon/ files
        # cannot shadow the installed package.
        [sys.executable, "-P", "-m", "mkdocs", "build", "--strict", "-f", str(project / "mkdocs.yml"),
         "-d", str(site)],
        cwd=project, env=env, capture_output=True, text=True, timeout=240,
    )


def _copy_project(dest: Path) -> Path:
    """What the docs build reads, copied: mkdocs.yml, docs/, README.md and the files the
    generator reads by path (shipped configs, message sources)."""
    dest.mkdir()
    shutil.copy(ROOT / "mkdocs.yml", dest / "mkdocs.yml")
    shutil.copy(ROOT / "README.md", dest / "README.md")
    shutil.copytree(DOCS, dest / "docs", ignore=shutil.ignore_patterns("__pycache__"))
    for rel in (*gen.SHIPPED_CONFIGS, *gen.MESSAGE_SOURCES):
        (dest / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / rel, dest / rel)
    return dest


def _markdown_pages() -> list[tuple[str, str]]:
    pages = [(str(p.relative_to(ROOT)), p.read_text()) for p in sorted(DOCS.rglob("*.md"))]
    return [*pages, ("README.md", (ROOT / "README.md").read_text())]


# --- the build ---------------------------------------------------------------------------------


def test_docs_build_strictly(tmp_path: Path) -> None:
    result = _mkdocs(ROOT, tmp_path / "site")
    assert result.returncode == 0, result.stdout + result.stderr
    for page in gen.GENERATED:
        html = tmp_path / "site" / page.removesuffix(".md") / "index.html"
        assert html.is_file(), f"generated page {page} missing from the site"


def test_a_broken_link_fails_the_build(tmp_path: Path) -> None:
    project = _copy_project(tmp_path / "project")
    (project / "docs" / "tutorials" / "simulated-rig.md").write_text(
        (project / "docs" / "tutorials" / "simulated-rig.md").read_text()
        + "\nSee [nothing](../no-such-page.md).\n"
    )
    result = _mkdocs(project, tmp_path / "site")
    assert result.returncode != 0
    assert "no-such-page.md" in result.stdout + result.stderr


def test_a_page_naming_a_flag_that_does_not_exist_fails_the_build(tmp_path: Path) -> None:
    project = _copy_project(tmp_path / "project")
    page = project / "docs" / "how-to" / "service.md"
    page.write_text(page.read_text() + "\n`microrig run --no-such-flag` and `[loop] no_such_key`\n")
    result = _mkdocs(project, tmp_path / "site")
    assert result.returncode != 0
    out = result.stdout + result.stderr
    assert "--no-such-flag" in out and "[loop] no_such_key" in out


# --- names in the hand-written pages ----------------------------------------------------------------


def test_every_flag_command_and_config_key_the_pages_name_exists() -> None:
    assert gen.doc_problems(_markdown_pages()) == []


def test_the_name_check_finds_what_does_not_exist() -> None:
    text = "\n".join([
        "`microrig run --duration 5 --bogus`",          # a flag of another command, or none
        "`microrig frobnicate`",                        # no such command
        "`microrig devices probe --steps 3`",           # --steps belongs to devices move
        "```sh", "sudo -u microrig microrig estop --locale", "```",
        "`--not-a-flag`",
        "Set `[foxglove] allow_remote` and `[foxglove] allow_everything`.",
        "control.margin and limits.hard_min_separation exist; limits.hard_max_separation does not.",
        "stages.upper.axes.bx.step exists; stages.upper.axes.bx.stepsize does not.",
    ])
    problems = gen.doc_problems([("page.md", text)])
    expected = [
        "flag --bogus of microrig run",
        "command microrig frobnicate",
        "flag --steps of microrig devices probe",
        "flag --locale of microrig estop",
        "flag --not-a-flag",
        "config key [foxglove] allow_everything",
        "config key limits.hard_max_separation",
        "config key stages.upper.axes.bx.stepsize",
    ]
    for item in expected:
        assert any(item in p for p in problems), (item, problems)
    assert len(problems) == len(expected), problems


def test_names_that_exist_pass_the_check() -> None:
    text = "\n".join([
        "`microrig goal 0 1 2.5 mm --posture 0 5 deg --json`",
        "`microrig config check /etc/microrig/microrig.toml --json`",
        "`microrig devices move --driver sigma-shot --port /dev/ttyUSB1 --axis 1 --steps 400`",
        "`/etc/microrig/microrig.toml`, `deploy/microrig.service`, `/dev/microrig/sigma`",
        "`[recording] image_format`, `cameras.i.exposure`, `[stages.upper.axes.bx] step`",
        "`foxglove.CompressedImage`, `daemon/runtime/loop.py`, `daemon.control.pose`",
    ])
    assert gen.doc_problems([("page.md", text)]) == []


def test_readme_is_at_most_150_lines() -> None:
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150


# --- the generated reference ---------------------------------------------------------------------


def test_cli_reference_has_every_command_and_flag() -> None:
    page = gen.cli_page()
    commands = gen.commands()
    assert ("run",) in commands and ("devices", "probe") in commands
    for path, parser in commands.items():
        assert f"## `{' '.join(('microrig', *path))}`" in page
        for flag in gen.flags_of(parser) - {"-h", "--help"}:
            assert f"`{flag}`" in page, (path, flag)


def test_every_key_of_the_shipped_configs_is_in_the_config_reference() -> None:
    assert gen.uncovered_config_keys() == []
    page = gen.config_page()
    for pattern in gen.key_patterns():
        assert f"`{gen._cell(pattern)}`" in page
    keys = [k for rel in gen.SHIPPED_CONFIGS for k in gen.file_keys(ROOT / rel)]
    assert "stages.upper.axes.bx.max_velocity" in keys and "foxglove.allow_remote" in keys


def test_the_config_key_check_refuses_unknown_keys() -> None:
    assert gen.known_key("stages.tilt.axes.arx.step")
    assert gen.known_key("sim.start.bz")
    assert not gen.known_key("stages.tilt.axes.arx.speed")
    assert not gen.known_key("loop.periode")


def test_telemetry_and_recording_references_cover_the_code() -> None:
    from daemon.recording import recorder, schemas
    from daemon.telemetry import keys

    telemetry = gen.telemetry_page()
    for name in keys.COMMAND_NAMES:
        assert f"microrig/RIG/cmd/{name}" in telemetry
    recording = gen.recording_page()
    for topic, schema in recorder.TOPIC_SCHEMAS.items():
        assert f"`{topic}`" in recording and schema in recording
    for name in schemas.SCHEMAS:
        assert f"## {name}" in recording


# --- messages -----------------------------------------------------------------------------------


def test_every_hold_fault_and_refusal_message_has_a_row() -> None:
    assert gen.message_problems() == []


def test_the_message_extractor_reads_the_code() -> None:
    found = gen.code_messages()
    assert "stale frame from camera … (… ms old)" in found
    assert "axis … hit its … limit switch" in found
    assert "faults cleared" in found and "operator e-stop" in found
    assert len(found) >= 40


def test_a_new_hazard_message_without_a_row_is_found() -> None:
    source = 'def f(h, name):\n    h.append(Hazard("new", f"brand new hazard on {name}", latched=True))\n'
    found = gen.messages_in_source(source, "daemon/runtime/loop.py")
    assert list(found) == ["brand new hazard on …"]
    rows = {m.text for m in gen.MESSAGES}
    assert "brand new hazard on …" not in rows


def test_the_messages_page_lists_every_row() -> None:
    page = gen.messages_page()
    for m in gen.MESSAGES:
        cell = m.text.replace("|", "\\|")
        assert f"`{cell}`" in page
    assert re.search(r"\| `GarbledReplyError` \|", page)


def test_the_modules_page_lists_every_module() -> None:
    page = gen.modules_page()
    for package in gen.MODULE_PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            if "__pycache__" not in path.parts:
                assert f"`{path.relative_to(ROOT)}`" in page
    assert "| `daemon/runtime/modes.py` | The rig's safety modes" in page


# --- the performance page (docs/gen_performance.py from docs/bench.json) ----------------------


def _load_performance_generator():
    spec = importlib.util.spec_from_file_location("gen_performance", DOCS / "gen_performance.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


perf = _load_performance_generator()


def _fresh_bench_document(monkeypatch: pytest.MonkeyPatch) -> dict:
    """What tests/bench/record.py writes for a run of one bench with two figures (no bench run)."""
    from tests.bench import record

    monkeypatch.setattr(record, "_STATE", record._State())
    record.begin("2026-12-24T00:00:00+00:00", [])
    record.start("bench_geometry")
    record.figure("one call", 1.5, "µs", "median")
    record.figure("not measured", float("nan"), "ms")
    return record.document()


def test_the_bench_json_schema_is_what_the_page_generator_reads(monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from tests.bench import record

    assert record.SCHEMA == perf.SCHEMA
    assert {f.name for f in dataclasses.fields(record.Figure)} == set(perf.FIGURE_KEYS)
    assert {f.name for f in dataclasses.fields(record.BenchRun)} == set(perf.BENCH_KEYS)
    doc = _fresh_bench_document(monkeypatch)
    assert set(doc) == set(perf.TOP_KEYS) and set(doc["machine"]) == set(perf.MACHINE_KEYS)
    assert perf.problems(doc) == []
    assert doc["figures"][1]["value"] is None  # NaN is not JSON: written as null
    page = perf.page(doc)
    assert f"| geometry | one call | 1.50 µs | median | `{record.bench_command('geometry')}` |" in page
    assert "not measured" in page


def test_the_checked_in_bench_json_is_valid_and_every_figure_names_its_command() -> None:
    from tests.bench.__main__ import _names, _parser

    doc = perf.load(perf.BENCH_JSON)  # raises naming the field on any schema problem
    assert doc["figures"], "docs/bench.json has no figures"
    benches = {n.removeprefix("bench_") for n in _names()}
    for fig in doc["figures"]:
        words = fig["command"].split()
        assert words[words.index("-m") + 1] == "tests.bench", fig
        args = _parser().parse_args(words[words.index("-m") + 2:])
        assert args.names == [fig["bench"]] and fig["bench"] in benches, fig


def test_the_performance_page_is_what_the_bench_json_gives() -> None:
    assert (DOCS / "performance.md").read_text() == perf.build(), (
        "docs/performance.md is stale or edited by hand: run `python docs/gen_performance.py`"
    )


def test_a_bench_json_that_breaks_the_schema_is_refused_naming_the_field(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import json

    doc = _fresh_bench_document(monkeypatch)
    doc["figures"][0]["command"] = "sleep 1"
    del doc["figures"][1]["unit"]
    doc["machine"]["cores"] = "two"
    found = perf.problems(doc)
    assert any(p.startswith("bench.figures[0].command") for p in found), found
    assert "bench.figures[1].unit: missing" in found, found
    assert any(p.startswith("bench.machine.cores") for p in found), found
    path = tmp_path / "bench.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(perf.BenchJsonError, match=r"bench\.json: .*figures\[0\]\.command"):
        perf.load(path)
