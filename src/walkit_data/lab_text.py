"""Lab text files as spreadsheets and editors save them: BOM, CRLF, `;` or tab, decimal commas.

A schedule.csv saved by Excel as "CSV UTF-8" starts with a byte order mark; one saved in a
Portuguese (or German, French...) locale is `;`-separated with decimal commas (`1,5`); Notepad
writes a BOM into a stamps .txt. Each is read as meant, and the choice made is kept in a
`TextFormat` that sync names in sync.json (`text_formats`), so that a reader can check it.

Detection, in order: the encoding (a UTF-8 or UTF-16 byte order mark, else UTF-8, else the
Windows code page 1252 that Excel's plain "CSV" uses); the line ends; for a table, the separator
that splits its header row into the most columns (`,`, `;`, tab); then decimal commas in the
numeric columns.
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

_BOMS: Final = (
    (b"\xef\xbb\xbf", "utf-8", "UTF-8 with BOM"),
    (b"\xff\xfe", "utf-16-le", "UTF-16 with BOM"),
    (b"\xfe\xff", "utf-16-be", "UTF-16 with BOM"),
)
_SEPARATORS: Final = {",": "','", ";": "';'", "\t": "tab"}
_DECIMAL_COMMA: Final = re.compile(r"[+-]?\d*,\d+")


@dataclass(frozen=True)
class TextFormat:
    """How a text file was read."""

    encoding: str  # "UTF-8", "UTF-8 with BOM", "UTF-16 with BOM", "Windows-1252"
    line_ends: str  # "LF", "CRLF", "CR" (or "none": a single line)
    separator: str  # "','", "';'", "tab", "white space"
    decimal: str  # "point" or "comma"

    def describe(self) -> str:
        """One line: `UTF-8 with BOM, CRLF, ';'-separated, decimal comma`."""
        separated = (
            "white space-separated"
            if self.separator == "white space"
            else (f"{self.separator}-separated")
        )
        return f"{self.encoding}, {self.line_ends}, {separated}, decimal {self.decimal}"


def decode(data: bytes) -> tuple[str, str, str]:
    """The text of a file's bytes, its encoding's name and its line ends.

    Returns:
        (text without the byte order mark, encoding name, line ends).
    """
    for bom, codec, name in _BOMS:
        if data.startswith(bom):
            # lstrip: a file a tool re-saved may carry the mark twice
            text = data[len(bom) :].decode(codec, errors="replace").lstrip("\ufeff")
            return text, name, _line_ends(text)
    try:
        text, name = data.decode("utf-8"), "UTF-8"
    except UnicodeDecodeError:
        # Excel's plain "CSV" is the Windows code page; five bytes are undefined in it
        text, name = data.decode("cp1252", errors="replace"), "Windows-1252"
    return text, name, _line_ends(text)


def _line_ends(text: str) -> str:
    if "\r\n" in text:
        return "CRLF"
    if "\r" in text:
        return "CR"
    return "LF" if "\n" in text else "none"


def read_table(
    data: bytes, *, numeric: Sequence[str] = ()
) -> tuple[list[dict[str, str]], list[int], TextFormat]:
    """The rows of a CSV-like table (header row first) and how it was read.

    Header names are stripped and lower-cased; cells are stripped; blank rows are dropped. In
    the `numeric` columns a decimal comma (`1,5`; quoted where `,` is the separator) reads as
    `1.5`.

    Args:
        data: the file's bytes.
        numeric: header names (lower case) of the columns holding numbers.

    Returns:
        (rows as header -> cell, each row's line number in the file, the format), rows in
        file order.
    """
    text, encoding, line_ends = decode(data)
    header = next((line for line in text.splitlines() if line.strip()), "")
    separator = max(_SEPARATORS, key=lambda sep: (_fields(header, sep), sep == ","))
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=separator)
    table: list[tuple[int, list[str]]] = []
    for cells in reader:
        if any(cell.strip() for cell in cells):
            table.append((reader.line_num, [cell.strip() for cell in cells]))
    names = [name.lower() for name in table[0][1]] if table else []
    rows = [dict(zip(names, row, strict=False)) for _, row in table[1:]]
    lines = [number for number, _ in table[1:]]
    comma = False
    for row in rows:  # a comma inside a cell of a ','-separated file was quoted: a decimal too
        for column in numeric:
            value = row.get(column, "")
            if _DECIMAL_COMMA.fullmatch(value):
                row[column] = value.replace(",", ".")
                comma = True
    found = TextFormat(encoding, line_ends, _SEPARATORS[separator], "comma" if comma else "point")
    return rows, lines, found


def _fields(line: str, separator: str) -> int:
    return len(next(csv.reader([line], delimiter=separator), []))


def number_tokens(text: str) -> tuple[list[list[str]], str, str]:
    """The number tokens of each line of a stamps file, with decimal commas made points.

    Numbers are separated by white space, `;`, or `,` where commas are not decimal commas:
    a comma is one when the file holds no `.` and every comma sits in a number whose integer
    part has at most 12 digits (seconds; a nanosecond count has 19).

    Returns:
        (per line its tokens, the separator's name, "comma" or "point").
    """
    has_point = "." in text
    commas = re.findall(r"(\d*),\d", text)
    decimal_comma = bool(commas) and not has_point and all(len(head) <= 12 for head in commas)
    if ";" in text:
        separator = "';'"
    elif "\t" in text:
        separator = "tab"
    elif "," in text and not decimal_comma:
        separator = "','"
    else:
        separator = "white space"
    splitter = re.compile(r"[\s;]+" if decimal_comma else r"[\s;,]+")
    lines = []
    for line in text.splitlines():
        tokens = [t for t in splitter.split(line) if t]
        lines.append([t.replace(",", ".") for t in tokens] if decimal_comma else tokens)
    return lines, separator, "comma" if decimal_comma else "point"


__all__ = ["TextFormat", "decode", "number_tokens", "read_table"]
