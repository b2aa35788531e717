"""Integer ranges: ``"0-4,7"`` <-> ``[0, 1, 2, 3, 4, 7]``, and the errors that name the text."""

import subprocess
import sys

import pytest

from nudge.bench.kit.ranges import format_ints, parse_ints


@pytest.mark.parametrize("text, ints", [
    ("0-4,7", [0, 1, 2, 3, 4, 7]),
    ("7", [7]),
    ("3-3", [3]),
    (" 10 - 12 , 5 ", [10, 11, 12, 5]),   # spaces allowed, the order as written
    ("1,1", [1, 1]),
    ("1,,2,", [1, 2]),                    # empty parts skipped
    ("", []),
])
def test_parse(text, ints):
    assert parse_ints(text) == ints


@pytest.mark.parametrize("ints, text", [
    ([0, 1, 2, 3, 4, 7], "0-4,7"),
    ([7, 3, 4, 3], "3-4,7"),              # sorted, duplicates dropped
    ([5], "5"),
    ([1, 3, 5, 6], "1,3,5-6"),
    ([], ""),
])
def test_format_and_round_trip(ints, text):
    assert format_ints(ints) == text
    assert parse_ints(text) == sorted(set(ints))


def test_format_separator():
    assert format_ints(range(10, 25), sep=", ") == "10-24"
    assert format_ints([0, 2, 3, 9], sep=", ") == "0, 2-3, 9"
    assert parse_ints("0, 2-3, 9") == [0, 2, 3, 9]


def test_reversed_range_says_how_to_write_it():
    with pytest.raises(ValueError, match="^3-1 is a reversed range: write 1-3$"):
        parse_ints("0,3-1")


@pytest.mark.parametrize("text, part", [("a", "a"), ("1-", "1-"), ("-1", "-1"), ("1-2-3", "1-2-3"),
                                         ("2.5", "2.5"), ("0-4;7", "0-4;7")])
def test_garbage_names_the_part_and_the_text(text, part):
    with pytest.raises(ValueError) as e:
        parse_ints(f"0,{text}")
    assert repr(part) in str(e.value) and repr(f"0,{text}") in str(e.value)


def test_torch_free():
    """The module itself imports no torch (loaded alone: ``import nudge`` imports the library)."""
    code = ("import importlib.util, pathlib, sys; "
            "root = pathlib.Path(importlib.util.find_spec('nudge').origin).parent; "
            "spec = importlib.util.spec_from_file_location('ranges', root / 'bench' / 'kit' / 'ranges.py'); "
            "spec.loader.exec_module(importlib.util.module_from_spec(spec)); "
            "assert 'torch' not in sys.modules, 'ranges imports torch'")
    subprocess.run([sys.executable, "-c", code], check=True)
