"""rheobatch.records.parse: every reading rule on small hand-written files."""
import numpy as np
import pytest

from rheobatch.errors import InputError
from rheobatch.records.parse import read_table

ROWS = np.array([[0.0, 0.0, 0.1], [0.5, 0.01, 0.25], [1.0, 0.02, 0.5], [1.5, 0.03, 0.75]])


def _write(tmp_path, text, name="r.csv", encoding="utf-8"):
    p = tmp_path / name
    p.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
    return p


def _rows(sep=",", dec=".", end=""):
    return "".join(sep.join(f"{x:g}".replace(".", dec) for x in r) + end + "\n" for r in ROWS)


@pytest.mark.parametrize("sep", [",", ";", "\t", " "])
def test_separators(tmp_path, sep):
    t = read_table(_write(tmp_path, f"t{sep}d{sep}F\n" + _rows(sep)))
    assert t.sep == sep and t.names == ["t", "d", "F"] and np.array_equal(t.data, ROWS)


@pytest.mark.parametrize("sep", [";", "\t"])
def test_decimal_comma(tmp_path, sep):
    t = read_table(_write(tmp_path, f"t{sep}d{sep}F\n" + _rows(sep, ",")))
    assert t.decimal == "," and np.array_equal(t.data, ROWS)


def test_preamble_units_row_bom_and_trailing_column(tmp_path):
    text = ("Test: gel 4\nOperator: A. N. Other\n\nSpecimen,10 mm,\n\n"
            "\"Time\",\"Disp\",\"Load\",\n\"Sec\",\"mm\",\"g\",\n" + _rows(",", ".", ","))
    t = read_table(_write(tmp_path, "\ufeff" + text))
    assert t.encoding == "UTF-8 with a byte-order mark"
    assert t.preamble == ["Test: gel 4", "Operator: A. N. Other", "Specimen,10 mm,"]
    assert t.names == ["Time", "Disp", "Load"] and t.row_units == ["Sec", "mm", "g"]
    assert np.array_equal(t.data, ROWS)
    assert "r.csv: a trailing empty column (lines end in the separator) dropped" in t.notes


def test_quoted_numbers_and_blank_lines(tmp_path):
    body = "".join(",".join(f'"{x:g}"' for x in r) + "\n\n" for r in ROWS)
    t = read_table(_write(tmp_path, "t,d,F\n" + body))
    assert np.array_equal(t.data, ROWS)


def test_utf16_and_windows_1252(tmp_path):
    t = read_table(_write(tmp_path, "\ufeffTime (s)\tPos (µm)\tF (N)\n" + _rows("\t"), encoding="utf-16-le"))
    assert t.encoding == "UTF-16" and t.names[1] == "Pos (µm)" and np.array_equal(t.data, ROWS)
    t = read_table(_write(tmp_path, "Time (s);Pos (µm);F (N)\n" + _rows(";", ","), encoding="cp1252"))
    assert t.encoding == "Windows-1252" and t.names[1] == "Pos (µm)"


def test_nul_on_the_first_line_only(tmp_path):
    """WinTest ends its file-name line with a NUL byte."""
    t = read_table(_write(tmp_path, b"export.csv\x00\r\n" + ("t,d,F\r\n" + _rows()).encode()))
    assert t.preamble == ["export.csv"] and np.array_equal(t.data, ROWS)
    with pytest.raises(InputError) as e:
        read_table(_write(tmp_path, ("t,d,F\n" + _rows()).encode() + b"\x00\x01\x02"))
    assert str(e.value) == ("record: r.csv is not a text file (binary byte at offset 53); export the test as text "
                            "(CSV or TXT)")


def test_a_workbook_is_named(tmp_path):
    with pytest.raises(InputError, match=r"^record: r.xlsx is not a text file \(it is a zip archive, as an .xlsx"):
        read_table(_write(tmp_path, b"PK\x03\x04\x14\x00" + bytes(range(256)), name="r.xlsx"))


def test_footer_is_ignored_and_said(tmp_path):
    t = read_table(_write(tmp_path, "t,d,F\n" + _rows() + "\nEnd of test\nPeak load,0.75\n"))
    assert np.array_equal(t.data, ROWS)
    assert t.notes == ["r.csv: 2 line(s) of text after the table ignored (from line 7: 'End of test')"]


def test_repeated_header_starts_a_segment(tmp_path):
    head = "\"Time\",\"Disp\",\"Load\",\n\"Sec\",\"mm\",\"N\",\n"
    t = read_table(_write(tmp_path, "export.csv\n" + head + _rows(end=",") + "\n" + head + _rows(end=",")))
    assert t.segments == [0, 4] and np.array_equal(t.data, np.vstack([ROWS, ROWS]))
    assert "r.csv: 2 segments (the header repeats inside the table); joined in time" in t.notes


def test_a_bad_line_inside_the_table_is_named(tmp_path):
    rows = _rows().splitlines() * 3
    text = "t,d,F\n" + "\n".join(rows[:5] + ["0.7,oops,0.3"] + rows[5:]) + "\n"
    with pytest.raises(InputError) as e:
        read_table(_write(tmp_path, text))
    assert str(e.value) == "record: r.csv: line 7 is not a row of 3 numbers: '0.7,oops,0.3'"


def test_line_of_row_skips_blank_lines(tmp_path):
    t = read_table(_write(tmp_path, "pre\nt,d,F\n\n" + _rows().replace("\n", "\n\n")))
    assert [t.line_of_row(r) for r in range(4)] == [4, 6, 8, 10]


@pytest.mark.parametrize("text,message", [
    ("", "record: r.csv is empty"), ("\n \n", "record: r.csv is empty"),
    ("Time,Disp,Load\nSec,mm,N\n", "record: r.csv has no data rows (its last lines are not rows of numbers separated "
                                   "by tabs, ';', ',' or spaces)"),
])
def test_empty_and_header_only(tmp_path, text, message):
    with pytest.raises(InputError) as e:
        read_table(_write(tmp_path, text))
    assert str(e.value) == message


def test_old_mac_line_ends_and_a_dos_end_mark(tmp_path):
    t = read_table(_write(tmp_path, ("t,d,F\n" + _rows()).replace("\n", "\r").encode() + b"\x1a"))
    assert t.names == ["t", "d", "F"] and np.array_equal(t.data, ROWS)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match=r"^record: .*nope.csv not found$"):
        read_table(tmp_path / "nope.csv")
