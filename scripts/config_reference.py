"""Write docs/configuration-reference.md from the configuration dataclasses (``make config-reference``).

Every key of every kind of config file, walked from the file's root dataclass: its type, its
default (the dataclass default, or what its default_factory makes; "required" when none), its
bounds (the ``Range`` in its ``Annotated`` type, ``companion.bounds``) and the comment beside the
field in the source (the ``#`` lines directly above it, the trailing ``#`` comment on its line,
a string right after it), read with ``ast`` and ``tokenize``.  A dataclass's docstring (first
paragraph) introduces its section.  Nothing here restates a default but the files the loaders
fall back to for ``model:``/``control:`` (``REFS``; tests/test_config_reference.py checks them).

    python scripts/config_reference.py           # (re)write the page
    python scripts/config_reference.py --check   # exit 1 if the page on disk is not what this writes
    python scripts/config_reference.py --undocumented   # the keys with no comment in the source
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import io
import json
import re
import sys
import tokenize
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # run as `python scripts/config_reference.py` from a checkout
    sys.path.insert(0, str(REPO))

from companion.bounds import Range  # noqa: E402
from companion.config import _CompanionFile, _bare, _type_name  # noqa: E402
from companion.control.model import VehicleModel  # noqa: E402
from companion.control.settings import ControllerSettings  # noqa: E402
from companion.lab.scenario import DEFAULT_CONTROL, DEFAULT_MODEL, _ScenarioFile  # noqa: E402
from sim_vehicle.config import _SimVehicleFile  # noqa: E402

PAGE = REPO / "docs" / "configuration-reference.md"
CONFIGS = REPO / "configs"
REGENERATE = "make config-reference"


@dataclass(frozen=True)
class Kind:
    """One kind of config file: its root dataclass, under ``section:`` or at the top level."""

    title: str
    root: type
    section: str | None  # the file's one top-level key (None: the root's keys are the top level)
    loader: str
    about: str


DAEMON = Kind("Daemon", _CompanionFile, None, "companion.config.load_companion",
              "What the per-vehicle daemon reads (`companion --sysid N --config FILE`).")
CONTROL = Kind("Controller tuning", ControllerSettings, "control", "companion.config.load_control",
               "The controller's settings: the MPC, the formation law, the separation cells, the "
               "disturbance observer, the trajectory interface.  A daemon or a scenario names such a "
               "file in `control:` or gives the section inline.")
MODEL = Kind("Vehicle model", VehicleModel, "model", "companion.config.load_model",
             "The identified horizontal model of a vehicle (`companion identify` writes one).  A daemon, "
             "a scenario or the emulator names such a file in `model:` or gives the section inline.")
EMULATOR = Kind("Emulator", _SimVehicleFile, "sim_vehicle", "sim_vehicle.config.load_sim_vehicle",
                "The emulated vehicle (`sim-vehicle --config FILE`).  Times and rates are on the emulator's clock.")
SCENARIO = Kind("Scenario", _ScenarioFile, None, "companion.lab.scenario.load_scenario",
                "A lab run (`companion simulate FILE`, `companion swarm FILE`): the team, its starts, the "
                "mission and what the run must achieve.")
KINDS = (DAEMON, CONTROL, MODEL, EMULATOR, SCENARIO)


@dataclass(frozen=True)
class Ref:
    """A key (typed ``Any``) that takes a path to a file of another kind, or that file's section inline."""

    kind: Kind
    default: str | None  # the file the loader falls back to (relative to the config file), or None
    default_words: str = ""  # when there is no default file


# The loaders resolve these keys (section_or_file); their fallbacks are the loaders' (a test loads
# each kind without the key and checks that the file named here is the one read).
REFS: dict[tuple[type, str], Ref] = {
    (_CompanionFile, "model"): Ref(MODEL, "qball.yaml"),
    (_CompanionFile, "control"): Ref(CONTROL, "control.yaml"),
    (_SimVehicleFile, "model"): Ref(MODEL, "qball.yaml"),
    (_ScenarioFile, "model"): Ref(MODEL, DEFAULT_MODEL),
    (_ScenarioFile, "plant_model"): Ref(MODEL, None, "the `model` (the vehicles are what the controllers believe)"),
    (_ScenarioFile, "control"): Ref(CONTROL, DEFAULT_CONTROL),
}


def kind_of(path: Path) -> Kind:
    """The kind of a config file: a scenario under ``scenarios/``, else by its top-level keys."""
    if path.parent.name == "scenarios":
        return SCENARIO
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    if isinstance(data, dict) and len(data) == 1:
        for kind in (CONTROL, MODEL, EMULATOR):
            if kind.section in data:
                return kind
    return DAEMON


def config_files() -> list[Path]:
    return sorted(CONFIGS.rglob("*.yaml"))


# ---------------------------------------------------------------------------
# The comments beside the fields
# ---------------------------------------------------------------------------


@functools.cache
def _field_comments(module: str) -> dict[tuple[str, str], str]:
    """(class name, field name) -> the comment beside the field, for every top-level class of ``module``."""
    source = inspect.getsource(sys.modules[module])
    lines = source.splitlines()
    comments: dict[int, tuple[str, bool]] = {}  # line -> (text, alone on its line)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            row, col = tok.start
            comments[row] = (tok.string.lstrip("#").strip(), not lines[row - 1][:col].strip())
    out: dict[tuple[str, str], str] = {}
    for node in ast.parse(source).body:
        if not isinstance(node, ast.ClassDef):
            continue
        for i, stmt in enumerate(node.body):
            if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
                continue
            above: list[str] = []
            row = stmt.lineno - 1
            while row in comments and comments[row][1]:
                above.insert(0, comments[row][0])
                row -= 1
            end = stmt.end_lineno or stmt.lineno
            trailing = [comments[r][0] for r in range(stmt.lineno, end + 1) if r in comments and not comments[r][1]]
            after = node.body[i + 1] if i + 1 < len(node.body) else None
            value = after.value.value if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant) else None
            string = " ".join(value.split()) if isinstance(value, str) else ""  # an attribute docstring
            out[(node.name, stmt.target.id)] = " ".join(part for part in (*above, *trailing, string) if part)
    return out


def _owner(cls: type, name: str) -> type:
    """The class that declares field ``name``: ``cls`` or one of its bases."""
    return next(k for k in cls.__mro__ if name in k.__dict__.get("__annotations__", {}))


def field_comment(cls: type, name: str) -> str:
    """The comment beside field ``name`` where it is declared."""
    owner = _owner(cls, name)
    return _field_comments(owner.__module__).get((owner.__name__, name), "")


def intro(cls: type) -> str:
    """The first paragraph of the dataclass's own docstring (not the generated signature)."""
    doc = cls.__dict__.get("__doc__") or ""
    if doc.startswith(cls.__name__ + "("):  # dataclasses make one up when there is none
        return ""
    return " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())


# ---------------------------------------------------------------------------
# Types, defaults, bounds in words
# ---------------------------------------------------------------------------


def _range(tp: Any) -> Range | None:
    if get_origin(tp) is Annotated:
        return next((m for m in get_args(tp)[1:] if isinstance(m, Range)), None)
    if get_origin(tp) in (Union, types.UnionType):
        return next((r for r in map(_range, get_args(tp)) if r is not None), None)
    return None


def bounds(tp: Any) -> str:
    rule = _range(tp)
    if rule is None:
        return ""
    if rule.ge is not None and rule.le is not None and rule.gt is None and rule.lt is None:
        return f"`{rule.ge:g} .. {rule.le:g}`"
    return f"`{rule.describe('').strip()}`"


def _dataclass_in(tp: Any) -> type | None:
    """The dataclass a field holds (itself, optional, or as the items of a list), else None."""
    tp = _bare(tp)
    if get_origin(tp) in (Union, types.UnionType):
        inner = [o for o in get_args(tp) if o is not type(None)]
        return _dataclass_in(inner[0]) if len(inner) == 1 else None
    if get_origin(tp) is tuple:
        return _dataclass_in(get_args(tp)[0])
    return tp if isinstance(tp, type) and dataclasses.is_dataclass(tp) else None


def type_words(tp: Any) -> str:
    tp = _bare(tp)
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        words = " or ".join(type_words(o) for o in options if o is not type(None))
        return f"{words}, or null" if type(None) in options else words
    if origin is Literal:
        return "one of " + " | ".join(f"`{c}`" if isinstance(c, str) else f"`{_yaml(c)}`" for c in get_args(tp))
    if origin is tuple:
        item = get_args(tp)[0]
        return "a list of mappings" if _dataclass_in(item) else f"a list, each {type_words(item)}"
    words = _type_name(tp)
    if not words.startswith(("a ", "an ", "true")):
        raise TypeError(f"no words for config type {tp!r}: teach scripts/config_reference.py")
    return words


def _yaml(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value and value == value.strip() else json.dumps(value)
    if isinstance(value, tuple):
        return "[" + ", ".join(map(_yaml, value)) + "]"
    if isinstance(value, float):  # as YAML reads it back (1.0e-07: PyYAML takes 1e-07 for a string)
        return yaml.safe_dump(value).splitlines()[0]
    return repr(value)


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


# ---------------------------------------------------------------------------
# The walk
# ---------------------------------------------------------------------------


@dataclass
class Row:
    key: str
    type: str
    default: str
    bounds: str
    doc: str
    field: str  # module.Class.name where the field is declared
    commented: bool  # a comment beside the field (or, for a mapping, its dataclass's docstring)
    value: tuple[Any, ...] = ()  # (its default,) for a key with one that holds a number, a string, a list...


@dataclass
class Section:
    key: str  # dotted path of the mapping ("" for a file's top level)
    intro: str
    rows: list[Row]


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _sentences(*parts: str) -> str:
    """The non-empty parts as one text, each ending in a full stop (a comment is often a fragment)."""
    return " ".join(p if p.endswith((".", "!", "?")) else p + "." for p in parts if p)


def _instance(value: Any) -> bool:
    return dataclasses.is_dataclass(value) and not isinstance(value, type)


def walk(cls: type, prefix: str, lead: str, holders: list[tuple[str, Any]], out: list[Section]) -> None:
    """Append the section of ``cls`` at ``prefix``, then those of the mappings inside it.

    ``holders``: (key of an enclosing section, this section's value when that one is left out),
    for the defaults that a section's default_factory sets apart from its fields' own.
    """
    hints = get_type_hints(cls, include_extras=True)
    section = Section(prefix, _sentences(lead, intro(cls)), [])
    out.append(section)
    nested = []
    for f in dataclasses.fields(cls):
        key, tp, doc, default = _join(prefix, f.name), hints[f.name], field_comment(cls, f.name), _default(f)
        owner = _owner(cls, f.name)
        where = f"{owner.__module__}.{owner.__qualname__}.{f.name}"
        inner = _dataclass_in(tp)
        if _bare(tp) is Any:
            ref = REFS.get((cls, f.name))
            if ref is None:
                raise TypeError(f"{where}: a key typed Any; say in REFS (scripts/config_reference.py) what it takes")
            what = (f"A path to a {ref.kind.title.lower()} file, or that file's `{ref.kind.section}:` section "
                    f"inline: see [{ref.kind.title}](#{_slug(ref.kind.title)}).")
            shown = f"`{ref.default}`" if ref.default else ref.default_words
            section.rows.append(Row(key, "a path or a mapping", shown, "", _sentences(doc, what), where, bool(doc)))
            continue
        if default is dataclasses.MISSING:
            shown = "required"
        elif _instance(default):
            shown = "its keys' defaults" if default == inner() else "as its keys below say"  # type: ignore[misc]
        else:
            shown = f"`{_yaml(default)}`"
            others = [f"`{_yaml(getattr(v, f.name))}` when `{k}` is left out" for k, v in holders
                      if getattr(v, f.name) != default]
            if others:
                shown += " (" + "; ".join(others) + ")"
        if inner is None:
            section.rows.append(Row(key, type_words(tp), shown, bounds(tp), doc, where, bool(doc),
                                    () if default is dataclasses.MISSING else (default,)))
            continue
        listed = get_origin(_bare(tp)) is tuple
        sub = f"{key}[]" if listed else key
        section.rows.append(Row(key, type_words(tp), shown, "", _sentences(doc, f"Its keys: `{sub}` below."),
                                where, bool(doc or intro(inner))))
        inside = [(k, getattr(v, f.name)) for k, v in holders] + [(key, default)] if _instance(default) else []
        nested.append((inner, sub, f"Each item of `{key}`." if listed else "", inside))
    for inner, sub, lead, inside in nested:
        walk(inner, sub, lead, inside, out)


def sections(kind: Kind) -> list[Section]:
    """The sections of ``kind``'s page, its top level (or its one section) first."""
    out: list[Section] = []
    walk(kind.root, kind.section or "", "", [], out)
    return out


def undocumented() -> list[str]:
    """``kind: key (where)`` for each field with no comment in the source (a mapping's docstring counts), once."""
    seen: set[str] = set()
    out = []
    for kind in KINDS:
        for row in (r for s in sections(kind) for r in s.rows):
            if not row.commented and row.field not in seen:
                seen.add(row.field)
                out.append(f"{kind.title}: {row.key} ({row.field})")
    return out


# ---------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------

_CODE = re.compile(r"(``.+?``|`[^`]+`)")


def _prose(text: str, cell: bool = False) -> str:
    """Markdown of a comment or docstring: code spans as they are; outside them ``*`` escaped, and in a
    table cell ``|`` (Python-Markdown's tables do not split inside a code span, and print ``\\|`` there)."""
    out = []
    for i, part in enumerate(_CODE.split(text)):
        if i % 2 == 0:  # outside a code span
            part = part.replace("*", r"\*")
            part = part.replace("|", r"\|") if cell else part
        out.append(part)
    return "".join(out)


def _cell(text: str) -> str:
    return _prose(text, cell=True)


def _slug(title: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


def _files(kind: Kind) -> str:
    names = sorted({(p.parent / "*.yaml" if kind is SCENARIO else p).relative_to(REPO).as_posix()
                    for p in config_files() if kind_of(p) is kind})
    return ", ".join(f"`{n}`" for n in names) if names else "none in `configs/`"


def render() -> str:
    out = [
        "# Configuration reference",
        "",
        "This page is generated by `scripts/config_reference.py` from the configuration dataclasses: "
        "their types, defaults, bounds and the comments beside their fields.  Do not edit it by hand: "
        f"`{REGENERATE}` regenerates it, and `tests/test_config_reference.py` fails when it is out of date.",
        "",
        "Every file is YAML, loaded once at start-up and validated: an unknown key is refused (a typo never "
        "falls back to a default silently), and an error names the file, the key (dotted, list items as "
        "`[i]`) and what was expected.  A key left out takes its default; *required* keys have none.  "
        "*Bounds* are inclusive unless written with `>` or `<`.  A path in a config file is relative to "
        "the file that names it.  Keys are written dotted from the top of the file (`vehicles[]` for "
        "each item of a list).",
        "",
    ]
    for kind in KINDS:
        root = f"{kind.root.__module__}.{kind.root.__qualname__}"
        where = f"under `{kind.section}:`, the file's only key" if kind.section else "at the top level of the file"
        out += [
            f"## {kind.title}",
            "",
            _prose(kind.about),
            "",
            f"Files: {_files(kind)}.  Root type: `{root}`, {where}; loaded by `{kind.loader}`.",
            "",
        ]
        for s in sections(kind):
            out += [f"### `{s.key}`" if s.key else "### Top level", ""]
            if s.intro:
                out += [_prose(s.intro), ""]
            out += ["| Key | Type | Default | Bounds | Description |", "| --- | --- | --- | --- | --- |"]
            out += [f"| `{r.key}` | {_cell(r.type)} | {_cell(r.default)} | {_cell(r.bounds)} | {_cell(r.doc)} |"
                    for r in s.rows]
            out.append("")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the page on disk is out of date (write nothing)")
    parser.add_argument("--undocumented", action="store_true", help="list the keys with no comment in the source")
    args = parser.parse_args(argv)
    if args.undocumented:
        print("\n".join(undocumented()))
        return 0
    text = render()
    page = PAGE.relative_to(REPO).as_posix() if PAGE.is_relative_to(REPO) else str(PAGE)
    if args.check:
        current = PAGE.read_text(encoding="utf-8") if PAGE.exists() else None
        if current != text:
            why = "is missing" if current is None else "is out of date with the config dataclasses"
            print(f"{page} {why}: run `{REGENERATE}` (or `python scripts/config_reference.py`) and commit it",
                  file=sys.stderr)
            return 1
        print(f"{page} is up to date")
        return 0
    PAGE.parent.mkdir(parents=True, exist_ok=True)
    PAGE.write_text(text, encoding="utf-8")
    print(f"wrote {page}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
