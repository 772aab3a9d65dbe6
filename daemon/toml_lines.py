"""Where each key of a TOML document is written: ``key path -> line number``, for error messages.

``tomllib`` reports no positions, and tomlkit, which keeps the layout, exposes none either (a
key's line would have to be recovered from re-serialising what comes before it), while being a
second TOML parser that might accept what tomllib refuses. So this module scans text that
tomllib has already accepted: table headers, ``key = value`` lines (dotted and quoted keys
included) and the keys of inline tables, skipping over strings, arrays and comments. A key it
does not find falls back to the line of its nearest enclosing table (:func:`line_of`).
"""

from __future__ import annotations

import re
import tomllib

KeyPath = tuple[str, ...]

_BARE = re.compile(r"[A-Za-z0-9_-]+")


def key_lines(text: str) -> dict[KeyPath, int]:
    """Every table and key of ``text`` (valid TOML) -> the 1-based line where it first appears.
    Arrays of tables are not told apart (their keys map to the first table's lines)."""
    return _Scanner(text).scan()


def line_of(lines: dict[KeyPath, int], path: KeyPath) -> int | None:
    """The line of ``path``, else of its nearest enclosing table or key that has one."""
    for end in range(len(path), 0, -1):
        line = lines.get(path[:end])
        if line is not None:
            return line
    return None


class _Scanner:
    def __init__(self, text: str) -> None:
        self.text = text
        self.i = 0
        self.line = 1
        self.out: dict[KeyPath, int] = {}

    def scan(self) -> dict[KeyPath, int]:
        table: KeyPath = ()
        while True:
            self._skip_space(newlines=True)
            if self.i >= len(self.text):
                return self.out
            if self.text[self.i] == "[":
                double = self.text.startswith("[[", self.i)
                self.i += 2 if double else 1
                line = self.line
                table = self._key()
                self._skip_space()
                self.i += 2 if double else 1
                self._record(table, line)
            else:
                self._key_value(table)
            self._skip_line()

    # -------------------------------------------------------------------- pieces
    def _record(self, path: KeyPath, line: int) -> None:
        for end in range(1, len(path) + 1):
            self.out.setdefault(path[:end], line)

    def _key_value(self, table: KeyPath) -> None:
        line = self.line
        path = table + self._key()
        self._record(path, line)
        self._skip_space()
        if self._peek() == "=":
            self.i += 1
            self._skip_space()
            self._value(path)

    def _key(self) -> KeyPath:
        parts: list[str] = []
        while True:
            self._skip_space()
            parts.append(self._simple_key())
            self._skip_space()
            if self._peek() != ".":
                return tuple(parts)
            self.i += 1

    def _simple_key(self) -> str:
        ch = self._peek()
        if ch in ('"', "'"):
            start = self.i
            self._string()
            raw = self.text[start : self.i]
            try:
                return str(tomllib.loads(f"k = {raw}")["k"])
            except tomllib.TOMLDecodeError:
                return raw.strip("\"'")
        match = _BARE.match(self.text, self.i)
        if not match:
            self.i += 1  # not valid TOML; tomllib accepted it, so this does not happen
            return ""
        self.i = match.end()
        return match.group()

    def _value(self, path: KeyPath) -> None:
        ch = self._peek()
        if ch in ('"', "'"):
            self._string()
        elif ch == "[":
            self.i += 1
            while True:
                self._skip_space(newlines=True, comments=True)
                if self._peek() in ("]", ""):
                    self.i += 1
                    return
                self._value(path)
                self._skip_space(newlines=True, comments=True)
                if self._peek() == ",":
                    self.i += 1
        elif ch == "{":
            self.i += 1
            while True:
                self._skip_space()
                if self._peek() in ("}", ""):
                    self.i += 1
                    return
                self._key_value(path)
                self._skip_space()
                if self._peek() == ",":
                    self.i += 1
        else:  # number, boolean, date: up to a delimiter
            while self.i < len(self.text) and self.text[self.i] not in ",]}#\n":
                self.i += 1

    def _string(self) -> None:
        quote = self.text[self.i]
        if self.text.startswith(quote * 3, self.i):
            end = self.text.find(quote * 3, self.i + 3)
            end = len(self.text) if end < 0 else end + 3
            while self.text.startswith(quote, end) and end < len(self.text):  # """a""""
                end += 1
            self._advance(end)
            return
        j = self.i + 1
        while j < len(self.text) and self.text[j] not in (quote, "\n"):
            j += 2 if quote == '"' and self.text[j] == "\\" else 1
        self._advance(min(j + 1, len(self.text)))

    def _advance(self, to: int) -> None:
        self.line += self.text.count("\n", self.i, to)
        self.i = to

    def _skip_space(self, newlines: bool = False, comments: bool = False) -> None:
        while self.i < len(self.text):
            ch = self.text[self.i]
            if ch in " \t\r" or (newlines and ch == "\n"):
                if ch == "\n":
                    self.line += 1
                self.i += 1
            elif ch == "#" and (newlines or comments):
                end = self.text.find("\n", self.i)
                self.i = len(self.text) if end < 0 else end
            else:
                return

    def _skip_line(self) -> None:
        end = self.text.find("\n", self.i)
        self.i = len(self.text) if end < 0 else end

    def _peek(self) -> str:
        return self.text[self.i] if self.i < len(self.text) else ""
