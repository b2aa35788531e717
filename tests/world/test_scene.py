"""The scene format (``nudge.world.load_world``): what it reads, what it refuses, and a
seeded fuzz of its files. Every refusal is a ``ValueError`` naming the file (and, for an
entry, its index, name and key)."""

from __future__ import annotations

import random
import re
import time
import tracemalloc
from pathlib import Path

import pytest
import torch

from nudge.world import PRIMITIVE_TYPES, Box, Sphere, Union, load_world
from nudge.world.scene import MAX_OBSTACLES, MAX_SCENE_BYTES

ALL_TYPES = ("obstacles:\n"
             "  - {type: box, center: [0.5, 0, 0.3], half_extents: [0.05, 0.05, 0.05], rotation: [1, 0, 0, 0]}\n"
             "  - {type: box, name: shelf, center: [0.5, 0.4, 0.2], half_extents: [0.1, 0.02, 0.2],\n"
             "     rotation: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}\n"
             "  - {type: sphere, center: [0.4, -0.2, 0.5], radius: 0.06}\n"
             "  - {type: capsule, a: [0.3, 0.3, 0.0], b: [0.3, 0.3, 0.6], radius: 0.03}\n"
             "  - {type: cylinder, center: [0.6, 0, 0.1], radius: 0.05, half_height: 0.1, axis: [0, 0, 1]}\n"
             "  - {type: halfspace, normal: [0, 0, 1], offset: -0.5}\n")
# 529 bytes that expand to 9^8 (43 million) obstacles: the classic "billion laughs".
_LAUGHS = ("a: &a [{type: sphere, center: [0.4, 0.0, 0.5], radius: 0.06}]\n"
           + "".join(f"{n}: &{n} [{', '.join([f'*{p}'] * 9)}]\n" for p, n in zip("abcdefg", "bcdefgh"))
           + "obstacles: *h\n")
BOMB = _LAUGHS + "#" * (528 - len(_LAUGHS)) + "\n"


def _write(tmp_path: Path, text: str | bytes, name: str = "scene.yaml") -> Path:
    f = tmp_path / name
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    return f


def test_every_primitive_type_reads_with_its_fields(tmp_path):
    world = load_world(_write(tmp_path, ALL_TYPES))
    assert isinstance(world, Union) and len(world.sdfs) == 6
    assert [type(s).__name__ for s in world.sdfs] == ["Box", "Box", "Sphere", "Capsule", "Cylinder", "HalfSpace"]
    d, _ = world.distance(torch.tensor([[0.5, 0.0, 0.3], [0.5, 0.0, 0.45]], dtype=torch.float64))
    assert float(d[0]) == pytest.approx(-0.05) and float(d[1]) == pytest.approx(0.1)
    one = load_world(_write(tmp_path, "obstacles:\n  - {type: Sphere, center: [0, 0, 0], radius: 1e-1}\n"))
    assert isinstance(one, Sphere) and one.radius == pytest.approx(0.1)  # YAML 1.2's 1e-1 is a number here


def test_a_type_of_your_own_through_types(tmp_path):
    f = _write(tmp_path, "obstacles:\n  - {type: ball, center: [0, 0, 0], radius: 0.2}\n")
    with pytest.raises(ValueError, match=r"unknown type 'ball'; known: \['box', 'capsule'"):
        load_world(f)
    assert isinstance(load_world(f, types={**PRIMITIVE_TYPES, "ball": Sphere}), Sphere)


@pytest.mark.parametrize("text, match", [
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: true}\n",
     r"obstacles\[0\] \(sphere\): radius must be a number or a list of numbers .*, got True"),
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: " + "9" * 400 + "}\n",
     r"obstacles\[0\] \(sphere\): radius must be a number or a list of numbers \(each within float64's range\)"),
    ("obstacles:\n  - {type: box, name: shelf, center: [0, 0, yes], half_extents: [1, 1, 1]}\n",
     r"obstacles\[0\] \(box 'shelf'\): center must be a number or a list of numbers"),
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: '0.1'}\n", r"obstacles\[0\] \(sphere\): radius"),
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: 2001-01-01}\n", r"obstacles\[0\] \(sphere\): radius"),
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: .inf}\n", r"obstacles\[0\] \(sphere\): radius"),
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: -1.0}\n", r"obstacles\[0\] \(sphere\): radius"),
    ("obstacles:\n  - {type: box, center: [0, 0, 0], half_extents: [1, 2]}\n",
     r"obstacles\[0\] \(box\): half_extents must have shape \[3\]"),
    ("obstacles:\n  - {type: sphere, center: [0, 0, 0], radius: 1}\n  - {type: sphere, center: [1, 0, 0],"
     " radius: 1, radius: 2}\n", r"obstacles\[1\]: key 'radius' is given twice \(line 3\)"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: 1}]\nobstacles: []\n",
     r"top level: key 'obstacles' is given twice"),
    ("obstacles:\n  - {<<: {type: sphere}, center: [0, 0, 0], radius: 1}\n", r"obstacles\[0\]: merge keys"),
    ("obstacles:\n  - {type: sphere, centre: [0, 0, 0], radius: 1}\n",
     r"obstacles\[0\] \(sphere\): unknown field\(s\) \['centre'\]; a sphere takes \['center', 'radius'\]"),
    ("obstacles:\n  - {type: capsule, name: pole, a: [0, 0, 0], radius: 1}\n",
     r"obstacles\[0\] \(capsule 'pole'\): missing field\(s\) \['b'\]"),
    ("obstacles:\n  - {type: cone}\n", r"obstacles\[0\] has unknown type 'cone'; known:"),
    ("obstacles:\n  - {name: 3, type: box}\n", r"obstacles\[0\]: name must be a string"),
    ("obstacles:\n  - [box, 1]\n", r"obstacles\[0\] must be a mapping with a 'type'"),
    ("obstacles: []\n", "non-empty list 'obstacles'"),
    ("[1, 2]\n", "non-empty list 'obstacles'"),
    ("", "non-empty list 'obstacles'"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: 1}]\nframe: base\n",
     r"unknown top-level key\(s\) \['frame'\]"),
    ("a: &x 1\nobstacles: [{type: sphere, center: [0, 0, 0], radius: *x}]\n", "anchors and aliases"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: !!python/object:os.system 1}]\n", "not a readable scene"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: " + "9" * 5000 + "}]\n", "not a readable scene"),
    ("x: 1\n---\ny: 2\n", "expected a single document"),
    ("{", "not a readable scene"),
    ("[" * 10000, "nesting deeper than 8 levels"),
    ("obstacles: [{type: sphere, center: [0, 0, 0], radius: 1}]\x00\n", "not a readable scene"),
    (b"obstacles: [{type: sphere, center: [0, 0, 0], radius: 1}]\xff\n", "is not UTF-8"),
])
def test_refusals_name_the_file_and_the_entry(tmp_path, text, match):
    f = _write(tmp_path, text)
    with pytest.raises(ValueError, match=match) as exc:
        load_world(f)
    assert str(f) in str(exc.value)


def test_missing_files_and_folders_are_named(tmp_path):
    for p in (tmp_path / "nope.yaml", tmp_path):
        with pytest.raises(ValueError, match=f"cannot read the scene file '{re.escape(str(p))}'"):
            load_world(p)


def test_an_alias_bomb_fails_at_once_without_expanding(tmp_path):
    assert len(BOMB) == 529
    f = _write(tmp_path, BOMB)
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(ValueError, match=r"anchors and aliases .* are not allowed") as exc:
            load_world(f)
        elapsed = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert str(f) in str(exc.value) and "line 1" in str(exc.value)
    assert elapsed < 0.5 and peak < 5_000_000  # (it took 10 s and 1.8 GB before)


def test_the_size_cap_is_checked_before_reading(tmp_path):
    entry = "  - {type: sphere, center: [0.4, -0.2, 0.5], radius: 0.06}\n"
    f = _write(tmp_path, "obstacles:\n" + entry + "#" * MAX_SCENE_BYTES + "\n")
    t0 = time.perf_counter()
    with pytest.raises(ValueError, match=r"is 1,000,0\d\d bytes, over the 1,000,000-byte limit \(max_bytes\)"):
        load_world(f)
    assert time.perf_counter() - t0 < 0.5
    assert isinstance(load_world(f, max_bytes=2 * MAX_SCENE_BYTES), Sphere)
    zero = Path("/dev/zero")  # endless, with a size of 0: the cap holds while reading too
    if zero.exists():
        with pytest.raises(ValueError, match="holds more than 1,000 bytes, the limit"):
            load_world(zero, max_bytes=1000)


def test_the_obstacle_cap(tmp_path):
    entry = "  - {type: sphere, center: [0.4, -0.2, 0.5], radius: 0.06}\n"
    f = _write(tmp_path, "obstacles:\n" + entry * 51)
    with pytest.raises(ValueError, match=r"has 51 obstacles, over the limit of 50 \(max_obstacles\)") as exc:
        load_world(f, max_obstacles=50)
    assert str(f) in str(exc.value)
    assert len(load_world(f, max_obstacles=51).sdfs) == 51 and MAX_OBSTACLES == 1000
    # A long file stops being parsed once it holds more values than max_obstacles entries can.
    f = _write(tmp_path, "obstacles:\n" + entry * 1000)
    with pytest.raises(ValueError, match=r"more than 3,264 YAML values, more than max_obstacles entries hold"):
        load_world(f, max_obstacles=50)
    f = _write(tmp_path, "obstacles: [" + "0, " * 100_000 + "]\n")
    with pytest.raises(ValueError, match="more than 64,064 YAML values"):
        load_world(f)


VALID = ("obstacles:\n"
         "  - {type: box, name: table, center: [0.5, 0.0, -0.02], half_extents: [0.4, 0.6, 0.02]}\n"
         "  - {type: box, center: [0.45, 0.1, 0.3], half_extents: [0.05, 0.05, 0.05], rotation: [1, 0, 0, 0]}\n"
         "  - {type: sphere, name: ball, center: [0.4, -0.2, 0.5], radius: 0.06}\n"
         "  - {type: capsule, a: [0.3, 0.3, 0.0], b: [0.3, 0.3, 0.6], radius: 0.03}\n"
         "  - {type: cylinder, center: [0.6, 0.0, 0.1], radius: 0.05, half_height: 0.1, axis: [0, 0, 1]}\n"
         "  - {type: halfspace, normal: [0, 0, 1], offset: -0.5}\n")
VALID_BLOCK = ("obstacles:\n"
               "  - type: box\n    name: table\n    center: [0.5, 0.0, -0.02]\n    half_extents:\n"
               "      - 0.4\n      - 0.6\n      - 0.02\n"
               "  - type: cylinder\n    center: [0.6, 0.0, 0.1]\n    radius: 0.05\n    half_height: 0.1\n"
               "  - type: box\n    center: [0.45, 0.1, 0.3]\n    half_extents: [0.05, 0.05, 0.05]\n"
               "    rotation:\n      - [1, 0, 0]\n      - [0, 1, 0]\n      - [0, 0, 1]\n")
TOKENS = ["true", "false", "null", "~", ".inf", "-.inf", ".nan", "1e39", "-1e-3", "0", "'x'", "[]", "{}", "[1, 2]",
          "0.1", "-0.25", "1e-2", "+3", "0x10", "&a 1", "*a", "<<", "!!binary aGk=", "!!python/name:os.system",
          "2001-01-01", "9" * 400, "radius",
          "type", "center", "- ", ": ", ", ", "[", "]", "{", "}", "\t", "\n", "#", "'", '"', "\\", "\x00", "\x85"]


def _mutant(rng: random.Random) -> bytes:
    """A valid file (flow or block style) with 1-4 random edits (mostly one): a number, a key or any
    stretch replaced by a token, a token inserted, a line dropped or repeated, the text cut
    short; then maybe a byte flipped."""
    text = rng.choice([VALID, VALID_BLOCK])
    for _ in range(rng.choice([1, 1, 1, 2, 4])):
        if not text:
            break
        kind = rng.choice(["number", "number", "key", "insert", "replace", "line", "cut"])
        i = rng.randrange(len(text))
        if kind in ("number", "key"):
            found = list(re.finditer(r"-?\d+\.?\d*" if kind == "number" else r"\w+(?=:)", text))
            m = rng.choice(found) if found else None
            if m is not None:
                text = text[:m.start()] + rng.choice(TOKENS) + text[m.end():]
        elif kind == "insert":
            text = text[:i] + rng.choice(TOKENS) + text[i:]
        elif kind == "replace":
            j = min(len(text), i + rng.randint(1, 8))
            text = text[:i] + rng.choice(TOKENS) + text[j:]
        elif kind == "line":
            lines = text.splitlines(keepends=True)
            k = rng.randrange(len(lines))
            lines[k:k + 1] = rng.choice([[], [lines[k]] * rng.randint(2, 3)])
            text = "".join(lines)
        elif kind == "cut":
            text = text[:i]
    data = bytearray(text.encode("utf-8", "surrogatepass"))
    if data and rng.random() < 0.2:
        data[rng.randrange(len(data))] = rng.randrange(256)
    return bytes(data)


def test_fuzz_scene_files(tmp_path):
    """A world whose distances are finite, or a ValueError naming the file; nothing else."""
    rng = random.Random(24)
    points = torch.tensor([[0.5, 0.0, 0.3], [0.0, 0.0, 0.0], [2.0, -1.0, 1.5]], dtype=torch.float64)
    loaded = 0
    for i in range(300):
        f = _write(tmp_path, _mutant(rng), f"m{i}.yaml")
        try:
            world = load_world(f)
        except ValueError as exc:
            assert str(f) in str(exc), (f.read_bytes(), exc)
            continue
        d, g = world.distance(points)
        assert torch.isfinite(d).all() and torch.isfinite(g).all(), f.read_bytes()
        loaded += 1
    assert 15 <= loaded <= 285, loaded


def test_the_example_in_docs_scenes_md_runs():
    text = (Path(__file__).resolve().parents[2] / "docs" / "scenes.md").read_text()
    block = re.search(r"## Example\n\n```python\n(.*?)```", text, re.S).group(1)
    env: dict = {}
    exec(compile(block, "docs/scenes.md example", "exec"), env)
    assert isinstance(env["world"], Union) and isinstance(env["world"].sdfs[0], Box)
    assert float(env["dist"][0]) == pytest.approx(0.09)
    assert env["grad_q"].shape == (16, 7) and torch.isfinite(env["value"])
    yaml_block = re.search(r"```yaml\n(.*?)```", text, re.S).group(1)  # the reference scene reads too
    f = Path(env["scene"]).with_name("reference.yaml")
    f.write_text(yaml_block)
    assert len(load_world(f).sdfs) == 6
