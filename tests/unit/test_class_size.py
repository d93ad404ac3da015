"""No class of the package or the emulator is over 300 lines: past that a class holds more than one
thing (the codec's message families once sat in its framing class; they are companion.link.messages)."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
MAX_LINES = 300
# Over the limit when the check came in, to be split (each entry goes when its class is under).
NOT_YET = {
    "companion/lab/sitl.py:SitlRun",
}


def class_lengths() -> dict[str, int]:
    out = {}
    for pkg in ("companion", "sim_vehicle"):
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ClassDef):
                    assert node.end_lineno is not None
                    out[f"{rel}:{node.name}"] = node.end_lineno - node.lineno + 1
    return out


def test_no_class_is_over_300_lines():
    lengths = class_lengths()
    assert "companion/link/codec.py:Codec" in lengths  # the check sees the classes
    over = {name: n for name, n in lengths.items() if n > MAX_LINES and name not in NOT_YET}
    assert over == {}


def test_the_classes_still_to_split_are_still_over_the_limit():
    """Once one is split, it leaves NOT_YET (and stays under the limit from then on)."""
    lengths = class_lengths()
    assert {name: lengths.get(name) for name in NOT_YET if lengths.get(name, 0) <= MAX_LINES} == {}
