"""Text files read line by line: the lines of any UTF-8 text, one named error for anything else."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ltmvo.errors import DataError, LtmvoError
from ltmvo.textfiles import MAX_LINE_BYTES, read_lines

# text without line breaks of any kind (str.splitlines would split on them) and without NUL
_LINE = st.text(st.characters(blacklist_categories=("Cs", "Zl", "Zp", "Cc")), max_size=30)


@given(st.lists(_LINE, max_size=12), st.sampled_from(["\n", "\r\n"]))
def test_any_utf8_text_gives_its_non_empty_lines_with_their_numbers(lines: list[str], newline: str) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "t.txt"
        path.write_bytes(newline.join(lines).encode("utf-8"))
        expected = [(i + 1, line.strip()) for i, line in enumerate(lines) if line.strip()]
        assert list(read_lines(path)) == expected


def test_comments_and_a_byte_order_mark_are_dropped(tmp_path: Path) -> None:
    path = tmp_path / "rgb.txt"
    path.write_bytes(b"\xef\xbb\xbf# header\n\n1.0 rgb/a.png # first\n  2.0 rgb/b.png\n")
    assert list(read_lines(path, comment="#")) == [(3, "1.0 rgb/a.png"), (4, "2.0 rgb/b.png")]


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b"P0: 1 2 3\nP1: caf\xe9\n", r"t\.txt:2: not UTF-8 text \(byte 0xe9 at column 8\)"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"t\.txt:1: not UTF-8 text \(byte 0x89 at column 1\)"),
        (b"1.0\n2.0\x00\x00\x00\n", r"t\.txt:2: a NUL byte at column 4: a binary file"),
        (b"\xff\xd8\xff\xe0 JFIF", r"t\.txt:1: not UTF-8 text \(byte 0xff at column 1\)"),
        (b"1.0\n" + b"9" * (MAX_LINE_BYTES + 5), rf"t\.txt:2: a line longer than {MAX_LINE_BYTES} bytes"),
    ],
    ids=["latin-1", "png", "nul", "jpeg", "runaway-line"],
)
def test_binary_non_utf8_and_runaway_files_name_the_file_and_line(tmp_path: Path, data: bytes, message: str) -> None:
    path = tmp_path / "t.txt"
    path.write_bytes(data)
    with pytest.raises(DataError, match=message) as info:
        list(read_lines(path))
    assert isinstance(info.value, LtmvoError) and str(path) in str(info.value)


def test_an_unopenable_path_is_a_data_error(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"nope\.txt: cannot read the file"):
        list(read_lines(tmp_path / "nope.txt"))
    with pytest.raises(DataError, match="cannot read the file"):
        list(read_lines(tmp_path))  # a folder
