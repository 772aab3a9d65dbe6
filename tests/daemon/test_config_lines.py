"""Line numbers of TOML keys (daemon.toml_lines), which tomllib does not report: the layouts a lab
writes (dotted and quoted keys, inline tables, multi-line strings and arrays, comments), and a
fuzz: any document tomllib accepts is scanned without error, and every line found holds its key."""

from __future__ import annotations

import tomllib

import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.toml_lines import key_lines, line_of
from tests.depth import examples

TEXT = '''\
# a comment with = and [brackets]
top = 1
[rig]
name = "a # not a comment"
"quoted.key" = 2
notes = """
[not.a.table]
fake = 3
"""
[stages.upper]
axes.bx.channel = 1       # dotted key
axes.by = { channel = 2, step = "0.5 um" }
list = [
  1,  # comment inside an array
  [2, 3],
  "]",
]
'literal' = 'it''s'
after = true
'''


def test_key_lines_of_the_layouts_a_lab_writes() -> None:
    lines = key_lines(TEXT)
    assert lines[("top",)] == 2
    assert lines[("rig",)] == 3 and lines[("rig", "name")] == 4
    assert lines[("rig", "quoted.key")] == 5
    assert lines[("rig", "notes")] == 6
    assert ("not", "a", "table") not in lines and ("rig", "fake") not in lines  # inside a string
    assert lines[("stages", "upper")] == 10
    assert lines[("stages", "upper", "axes", "bx", "channel")] == 11
    assert lines[("stages", "upper", "axes", "by", "step")] == 12
    assert lines[("stages", "upper", "list")] == 13
    assert lines[("stages", "upper", "literal")] == 18
    assert lines[("stages", "upper", "after")] == 19


def test_a_key_not_written_falls_back_to_its_table() -> None:
    lines = key_lines(TEXT)
    assert line_of(lines, ("stages", "upper", "port")) == 10
    assert line_of(lines, ("nowhere", "x")) is None


# Keys that need no escapes (so the test can find them in the text): bare, or quoted for the
# space, dot, '#', '=' or '[' they hold.
keys = st.text(st.sampled_from("ab_-1 .#=[é"), min_size=1, max_size=6)
leaves = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=False),
    st.text(max_size=10),
    st.just('"""\n[x]\ny = 1\n"""'),
)
documents = st.recursive(
    st.dictionaries(keys, leaves, max_size=4),
    lambda children: st.dictionaries(
        keys, st.one_of(leaves, children, st.lists(leaves, max_size=3)), max_size=4
    ),
    max_leaves=16,
)


def _leaf_paths(node: dict, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for key, value in node.items():
        out.append((*prefix, key))
        if isinstance(value, dict):
            out.extend(_leaf_paths(value, (*prefix, key)))
    return out


@settings(max_examples=examples(300), deadline=None)
@given(documents, st.booleans())
def test_fuzz_every_key_of_any_document_is_found_on_its_line(document, multiline) -> None:
    text = tomli_w.dumps(document, multiline_strings=multiline)
    assert tomllib.loads(text) == document
    lines = key_lines(text)
    rows = text.split("\n")  # TOML lines: not str.splitlines, which also breaks at \x85 and others
    for path in _leaf_paths(document):
        line = lines.get(path)
        assert line is not None, (path, text)
        # the line is the key's own (its header, or `key = value`): it mentions the key
        assert path[-1] in rows[line - 1], (path, line, text)


@settings(max_examples=examples(300), deadline=None)
@given(st.text(max_size=200))
def test_fuzz_any_accepted_text_is_scanned(text: str) -> None:
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return
    for line in key_lines(text).values():
        assert 1 <= line <= text.count("\n") + 1
