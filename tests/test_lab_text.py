"""`walkit_data.lab_text`: a lab's CSV and TXT files as spreadsheets and editors save them."""

from __future__ import annotations

import pytest

from walkit_data.lab_text import decode, number_tokens, read_table

HEADER = "trial,circuit,speed_mps"


@pytest.mark.parametrize(
    ("data", "encoding"),
    [
        (b"\xef\xbb\xbftrial\n", "UTF-8 with BOM"),
        ("trial\n".encode("utf-16"), "UTF-16 with BOM"),  # Excel's "Unicode text"
        ("iluminação\n".encode(), "UTF-8"),
        ("iluminação\n".encode("cp1252"), "Windows-1252"),  # Excel's plain "CSV"
    ],
)
def test_the_encoding_is_told_by_its_bom_else_tried(data: bytes, encoding: str) -> None:
    text, name, _ = decode(data)
    assert name == encoding
    assert not text.startswith("\ufeff")
    assert text.rstrip("\n") in ("trial", "iluminação")


@pytest.mark.parametrize(
    ("text", "separator", "decimal"),
    [
        (f"{HEADER}\nT01,right-wide,0.7\n", "','", "point"),
        (f'{HEADER}\nT01,right-wide,"0,7"\n', "','", "comma"),  # quoted: a decimal comma
        (f"{HEADER.replace(',', ';')}\nT01;right-wide;0,7\n", "';'", "comma"),
        (f"{HEADER.replace(',', chr(9))}\nT01\tright-wide\t0,7\n", "tab", "comma"),
        (f"{HEADER.replace(',', ';')}\nT01;right-wide;0.7\n", "';'", "point"),
    ],
)
def test_a_table_reads_alike_whatever_its_separator(
    text: str, separator: str, decimal: str
) -> None:
    rows, lines, found = read_table(text.encode(), numeric=("speed_mps",))
    assert rows == [{"trial": "T01", "circuit": "right-wide", "speed_mps": "0.7"}]
    assert lines == [2]
    assert (found.separator, found.decimal) == (separator, decimal)


def test_header_case_blank_rows_crlf_and_line_numbers() -> None:
    data = b"\xef\xbb\xbf Trial ;Circuit;Speed_MPS\r\n\r\nT01;left-tight;1\r\n;;\r\nT02;x;0,5\r\n"
    rows, lines, found = read_table(data, numeric=("speed_mps",))
    assert [row["trial"] for row in rows] == ["T01", "T02"]
    assert rows[1]["speed_mps"] == "0.5"
    assert lines == [3, 5]  # the lines of the file, blank rows counted
    assert found.describe() == "UTF-8 with BOM, CRLF, ';'-separated, decimal comma"


@pytest.mark.parametrize(
    ("text", "tokens", "separator", "decimal"),
    [
        ("1614163462.5\n1614163462.53\n", ["1614163462.5", "1614163462.53"], "white space",
         "point"),
        ("1614163462,5\r\n1614163462,53\r\n", ["1614163462.5", "1614163462.53"], "white space",
         "comma"),
        ("1614163462,5;1614163462,53\n", ["1614163462.5", "1614163462.53"], "';'", "comma"),
        # integer nanoseconds joined by commas: 19-digit heads are no seconds, so "," separates
        ("1614163462500000000,1614163462530000000\n",
         ["1614163462500000000", "1614163462530000000"], "','", "point"),
        ("1614163462.5,1614163462.53\n", ["1614163462.5", "1614163462.53"], "','", "point"),
    ],
)  # fmt: skip
def test_stamp_tokens(text: str, tokens: list[str], separator: str, decimal: str) -> None:
    lines, found_separator, found_decimal = number_tokens(text)
    assert [token for line in lines for token in line] == tokens
    assert (found_separator, found_decimal) == (separator, decimal)
