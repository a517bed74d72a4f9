"""One text file of a test record -> a table of numbers, with every reading rule stated.

The rules, in the order they apply:
  - bytes: a UTF-8, UTF-8-with-BOM or UTF-16 (with BOM) file, else Windows-1252 (how a
    Windows logger writes "µm").  NUL bytes are allowed on the first line only (Bose WinTest
    ends the file-name line with one); a NUL elsewhere, or control bytes, mean a file that is
    not text, which is refused in one line (an .xlsx workbook is named as one);
  - separator and decimal mark: sniffed from the last lines of the file (tab, then ';', then
    ',', then runs of spaces); a decimal comma is read wherever the separator is not a comma;
  - the table starts at the first three consecutive rows of numbers with the separator's
    column count; everything before it is the preamble (free text, kept in the notes);
  - the header is the last non-blank line before the table; if that line holds unit words
    ("Sec", "mm", "g") under a line with as many cells, it is the units row and the header is
    the line above it;
  - cells may be quoted; a trailing empty column (lines that end in the separator) is dropped;
  - a repeated header (+ units row) inside the table starts a new segment (WinTest writes one
    block per scan); the segments are joined in time like the files of a split record;
  - lines of text after the last row of numbers are a footer and are ignored (said in notes);
    any other line that is not a row of numbers is an error naming the line.
"""
from __future__ import annotations

import io
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError

_NUM = {".": re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$"),
        ",": re.compile(r"^[+-]?(\d+,?\d*|,\d+)([eE][+-]?\d+)?$")}
_NAN = {"", "nan", "NaN", "NAN", "-nan", "N/A", "n/a", "NA", "-", "--"}
SEPARATORS = ("\t", ";", ",", " ")
# bytes a text file holds: tab, line feed, vertical tab, form feed, carriage return, ESC, and 0x20
# on; a NUL or another control byte past the first line means a binary file (a DOS end-of-file
# mark, 0x1a, is allowed at the very end)
_TEXT_BYTES = bytes([9, 10, 11, 12, 13, 27] + list(range(32, 256)))
SEP_NAME = {"\t": "tab", ";": "';'", ",": "','", " ": "spaces"}
FIELD = "record"


@dataclass
class Table:
    """The numbers of one file and how they were read."""
    path: str
    names: list[str]  # header cells as written (stripped of quotes and blanks)
    row_units: list[str] | None  # the units row's cells, or None
    data: np.ndarray  # (rows, columns) float
    sep: str
    decimal: str
    encoding: str
    preamble: list[str] = field(default_factory=list)
    segments: list[int] = field(default_factory=lambda: [0])  # first row of each segment
    notes: list[str] = field(default_factory=list)
    _text: str = field(default="", repr=False)
    _start: int = 0  # line index of the first data row

    @property
    def name(self) -> str:
        return Path(self.path).name

    def line_of_row(self, row: int) -> int:
        """1-based line number of data row `row` (for error messages; splits and rescans the lines)."""
        lines = self._text.split("\n")
        k = -1
        for i in range(self._start, len(lines)):
            if _is_numeric_row(_cells(lines[i], self.sep), self.decimal):
                k += 1
                if k == row:
                    return i + 1
        return len(lines)


HEAD = 400  # lines split off the top to find the preamble, header and units row (more only if needed)


def _head(text: str, n: int) -> list[str]:
    """The first n lines, and the rest of the text as one last item (no copy of every line)."""
    return text.split("\n", n)


def _tail(text: str, n: int) -> list[str]:
    """The last n non-blank lines."""
    out, end = [], len(text)
    while len(out) < n and end > 0:
        i = text.rfind("\n", 0, end)
        ln = text[i + 1:end]
        if ln.strip():
            out.append(ln)
        end = i if i >= 0 else 0
    return out[::-1]


def read_table(path) -> Table:
    """Read one record file; every failure is one InputError line on the field `record`."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(FIELD, f"{p} not found") from None
    except IsADirectoryError:
        raise InputError(FIELD, f"{p} is a folder; give the record's file(s)") from None
    except OSError as e:
        raise InputError(FIELD, f"cannot read {p}: {e.strerror or e}") from None
    text, encoding = decode(raw, p.name)
    if not text or text.isspace():
        raise InputError(FIELD, f"{p.name} is empty")
    if "\n" not in text and "\r" in text:
        text = text.replace("\r", "\n")  # old Mac line ends
    sep, dec, ncols = _sniff(_tail(text, 40), p.name)
    lines = _head(text, HEAD)
    start = _table_start(lines[:-1], sep, dec, ncols)
    if start is None:
        lines = text.split("\n")
        start = _table_start(lines, sep, dec, ncols)
    if start is None:  # pragma: no cover - the sniff found rows of numbers at the end
        raise InputError(FIELD, f"{p.name} has no data rows")
    header_i, units_i = _header(lines, start, sep, dec)
    names = _cells(lines[header_i], sep) if header_i is not None else []
    row_units = _cells(lines[units_i], sep) if units_i is not None else None
    preamble = [ln.strip() for ln in lines[:header_i if header_i is not None else start] if ln.strip()]
    t = Table(str(p), names, row_units, np.empty((0, 0)), sep, dec, encoding, preamble, _text=text, _start=start)
    t.data, t.segments = _numbers(t, lines, start, ncols, header_i, units_i)
    _trailing_empty(t)
    _name_columns(t)
    return t


def decode(raw: bytes, name: str) -> tuple[str, str]:
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
        try:
            return raw.decode("utf-16"), "UTF-16"
        except UnicodeDecodeError:
            raise InputError(FIELD, f"{name} starts with a UTF-16 mark but is not UTF-16 text") from None
    if raw[:4] == b"PK\x03\x04":
        raise InputError(FIELD, f"{name} is not a text file (it is a zip archive, as an .xlsx workbook is); "
                                "export the test as text (CSV or TXT)")
    raw = raw.rstrip(b"\x1a")
    first = raw.find(b"\n")
    first = len(raw) if first < 0 else first
    odd = raw.translate(None, _TEXT_BYTES)  # what is left once every text byte is deleted (fast, in C)
    if odd:
        bad = min((i for i in (raw.find(bytes([c]), first) for c in set(odd)) if i >= 0), default=-1)
        if bad >= 0:
            raise InputError(FIELD, f"{name} is not a text file (binary byte at offset {bad}); export the test as "
                                    "text (CSV or TXT)")
        raw = raw[:first].replace(b"\x00", b"") + raw[first:]
    if raw.startswith(b"\xef\xbb\xbf"):
        return raw[3:].decode("utf-8", errors="replace"), "UTF-8 with a byte-order mark"
    try:
        return raw.decode("utf-8"), "UTF-8"
    except UnicodeDecodeError:
        return raw.decode("cp1252", errors="replace"), "Windows-1252"


def _cells(line: str, sep: str) -> list[str]:
    parts = line.split() if sep == " " else line.split(sep)
    return [c.strip().strip('"').strip() for c in parts]


def _is_num(c: str, dec: str) -> bool:
    return bool(_NUM[dec].match(c))


def _is_numeric_row(cells: list[str], dec: str) -> bool:
    """Every cell a number or empty/NaN, and at least one number."""
    got = False
    for c in cells:
        if _NUM[dec].match(c):
            got = True
        elif c not in _NAN:
            return False
    return got


def _sniff(sample, name) -> tuple[str, str, int]:
    """(separator, decimal mark, column count): of the file's last 40 non-blank lines, the
    reading that makes the most of them rows of >= 2 numbers (ties: tab, ';', ',', spaces)."""
    best, score = None, 0
    for sep in SEPARATORS:
        rows = [_cells(ln, sep) for ln in sample]
        for dec in ((".",) if sep == "," else (".", ",")):
            good = [len(r) for r in rows if len(r) >= 2 and _is_numeric_row(r, dec)]
            if len(good) > score:
                best, score = (sep, dec, max(set(good), key=good.count)), len(good)
    if best is None:
        raise InputError(FIELD, f"{name} has no data rows (its last lines are not rows of numbers separated by "
                                "tabs, ';', ',' or spaces)")
    return best


def _table_start(lines, sep, dec, ncols) -> int | None:
    """The first of three consecutive rows of ncols numbers (or of the last rows), or None."""
    run = 0
    for i, ln in enumerate(lines):
        if not ln.strip():
            continue
        c = _cells(ln, sep)
        if len(c) == ncols and _is_numeric_row(c, dec):
            run += 1
            if run == 1:
                first = i
            if run == 3:
                return first
        else:
            run = 0
    return first if run else None


def _header(lines, start, sep, dec) -> tuple[int | None, int | None]:
    i = start - 1
    while i >= 0 and not lines[i].strip():
        i -= 1
    if i < 0:
        return None, None
    cand = _cells(lines[i], sep)
    j = i - 1
    while j >= 0 and not lines[j].strip():
        j -= 1
    if j >= 0 and _looks_like_units(cand):
        above = _cells(lines[j], sep)
        if abs(len(above) - len(cand)) <= 1 and not _is_numeric_row(above, dec):
            return j, i
    return i, None


def _looks_like_units(cells) -> bool:
    from .units import is_unit_word
    full = [c for c in cells if c]
    if not full or any(len(c) > 16 for c in full):
        return False
    return 2 * sum(is_unit_word(c) for c in full) >= len(full)


def _parse_block(text: str, sep: str, dec: str, ncols: int) -> np.ndarray:
    import pandas as pd
    data = io.BytesIO(text.encode("utf-8", "surrogatepass"))  # the C parser reads bytes faster than text
    df = pd.read_csv(data, sep=r"\s+" if sep == " " else sep, header=None, names=range(ncols), decimal=dec,
                     quotechar='"', dtype=float, skip_blank_lines=True, engine="c", na_values=sorted(_NAN),
                     keep_default_na=True)
    return df.to_numpy(dtype=float)


def _numbers(t: Table, lines, start, ncols, header_i, units_i):
    """The table's numbers: one pandas pass over the data lines (the fast path); where it
    fails, a line scan that finds repeated headers (new segments), a footer, or the bad line."""
    try:
        return _parse_block("\n".join(lines[start:]), t.sep, t.decimal, ncols), [0]
    except (ValueError, IndexError):
        pass
    lines = t._text.split("\n")  # the line scan needs every line apart
    header = lines[header_i].strip() if header_i is not None else None
    units = lines[units_i].strip() if units_i is not None else None
    blocks, cur, footer = [], [], 0
    for i in range(start, len(lines)):
        ln = lines[i]
        if not ln.strip():
            continue
        c = _cells(ln, t.sep)
        if len(c) == ncols and _is_numeric_row(c, t.decimal):
            if footer:
                raise InputError(FIELD, f"{t.name}: line {footer} is not a row of {ncols} numbers: "
                                        f"{lines[footer - 1].strip()[:60]!r}")
            cur.append(ln)
            continue
        s = ln.strip()
        if header is not None and s == header:
            if cur:
                blocks.append(cur)
            cur = []
            continue
        if units is not None and s == units:
            continue
        footer = footer or i + 1
    if cur:
        blocks.append(cur)
    if footer:
        n_text = sum(1 for ln in lines[footer - 1:] if ln.strip())
        t.notes.append(f"{t.name}: {n_text} line(s) of text after the table ignored "
                       f"(from line {footer}: {lines[footer - 1].strip()[:40]!r})")
    arrays, firsts, n = [], [], 0
    for b in blocks:
        firsts.append(n)
        try:
            arrays.append(_parse_block("\n".join(b), t.sep, t.decimal, ncols))
        except (ValueError, IndexError) as e:  # pragma: no cover - the scan classified every line
            raise InputError(FIELD, f"{t.name}: cannot read its numbers ({e})") from None
        n += len(arrays[-1])
    if len(blocks) > 1:
        t.notes.append(f"{t.name}: {len(blocks)} segments (the header repeats inside the table); joined in time")
    return np.vstack(arrays), firsts


def _trailing_empty(t: Table):
    if t.data.shape[1] > 1 and np.all(np.isnan(t.data[:, -1])) and (len(t.names) < t.data.shape[1] or
                                                                     not t.names[-1]):
        t.data = t.data[:, :-1]
        t.notes.append(f"{t.name}: a trailing empty column (lines end in the separator) dropped")


def _name_columns(t: Table):
    n = t.data.shape[1]
    names = [c for c in t.names]
    while len(names) > n and not names[-1]:
        names.pop()
    if t.row_units is not None:
        ru = list(t.row_units)[:n]
        t.row_units = ru + [""] * (n - len(ru))
    if not names:
        t.notes.append(f"{t.name}: no header line; columns are numbered 1..{n}")
    elif len(names) != n:
        t.notes.append(f"{t.name}: the header has {len(names)} cells for {n} columns of numbers")
    names = names[:n] + [f"column {k + 1}" for k in range(len(names), n)]
    t.names = [c or f"column {k + 1}" for k, c in enumerate(names)]
