"""docs/configuration-reference.md is what scripts/config_reference.py writes from the config dataclasses,
and it names every key the shipped config files use, with the code's defaults and bounds."""

import dataclasses
import importlib
import importlib.util
import re
import sys
from pathlib import Path
from typing import get_type_hints

import pytest
import yaml

from companion.bounds import Range
from companion.control.settings import MpcSettings
from companion.lab.scenario import NETWORKED_REQUIREMENTS
from tests.conftest import CONFIGS, REPO


def _load_script():
    spec = importlib.util.spec_from_file_location("config_reference", REPO / "scripts" / "config_reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


ref = _load_script()


# A | that is not escaped and not inside a code span (an even number of backticks after it)
_CELL_BORDER = re.compile(r"(?<!\\)\|(?=(?:[^`]*`[^`]*`)*[^`]*$)")


def _page() -> dict[str, dict[str, list[str]]]:
    """Section title -> key -> its table row's cells (type, default, bounds, description)."""
    out: dict[str, dict[str, list[str]]] = {}
    title = ""
    for line in ref.PAGE.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            title = line[3:]
            out[title] = {}
        elif line.startswith("| `"):
            cells = [c.strip() for c in _CELL_BORDER.split(line)[1:-1]]
            key = cells[0].strip("`")
            assert key not in out[title], f"{title}: {key} twice"
            out[title][key] = cells[1:]
    return out


def test_the_page_is_up_to_date():
    assert ref.PAGE.exists(), "docs/configuration-reference.md is missing: run `make config-reference`"
    assert ref.PAGE.read_text(encoding="utf-8") == ref.render(), (
        "docs/configuration-reference.md is out of date with the config dataclasses: run `make config-reference` and commit it")


def test_check_fails_on_a_stale_page_naming_the_fix(tmp_path, monkeypatch, capsys):
    stale = tmp_path / "configuration-reference.md"
    stale.write_text(ref.render().replace("`8`", "`9`", 1), encoding="utf-8")
    monkeypatch.setattr(ref, "PAGE", stale)
    assert ref.main(["--check"]) == 1
    err = capsys.readouterr().err
    assert "configuration-reference.md is out of date" in err and "make config-reference" in err
    stale.unlink()
    assert ref.main(["--check"]) == 1
    assert "is missing" in capsys.readouterr().err
    assert ref.main([]) == 0 and ref.main(["--check"]) == 0


def _check_keys(data: dict, prefix: str, title: str, page: dict, missing: list[str], where: str) -> None:
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else str(name)
        row = page[title].get(key)
        if row is None:
            missing.append(f"{where}: {key} (not in section {title!r})")
            continue
        if row[0] == "a path or a mapping":  # a file of another kind, or its section inline
            target = re.search(r"\[([^]]+)\]\(#", row[3])
            assert target, f"{title}: {key}: the description names no section"
            if isinstance(value, dict):
                section = ref.KINDS[[k.title for k in ref.KINDS].index(target[1])].section
                _check_keys(value, section, target[1], page, missing, f"{where} ({key} inline)")
        elif isinstance(value, dict):
            _check_keys(value, key, title, page, missing, where)
        elif isinstance(value, list) and any(isinstance(item, dict) for item in value):
            for item in value:
                _check_keys(item, key + "[]", title, page, missing, where)


def test_every_key_of_every_shipped_config_is_in_the_reference():
    page = _page()
    assert [k.title for k in ref.KINDS] == list(page), "one ## section per kind of file"
    missing: list[str] = []
    files = ref.config_files()
    assert CONFIGS / "companion.yaml" in files and CONFIGS / "scenarios" / "case2.yaml" in files
    for path in files:
        kind, data, name = ref.kind_of(path), yaml.safe_load(path.read_text(encoding="utf-8")), path.relative_to(REPO).as_posix()
        if kind.section:  # the file's one key, the section the page's keys start with
            assert list(data) == [kind.section], name
            _check_keys(data[kind.section], kind.section, kind.title, page, missing, name)
        else:
            _check_keys(data, "", kind.title, page, missing, name)
    assert not missing, "keys in configs/ the reference does not name:\n" + "\n".join(missing)


def test_each_shipped_config_loads_as_the_kind_the_reference_files_it_under():
    for path in ref.config_files():
        kind = ref.kind_of(path)
        module, _, name = kind.loader.rpartition(".")
        getattr(importlib.import_module(module), name)(path)  # a ConfigError if it is another kind


def test_defaults_bounds_and_comments_are_the_codes():
    page = _page()
    control, daemon, scenario = page["Controller tuning"], page["Daemon"], page["Scenario"]
    horizon = control["control.mpc.horizon"]
    assert horizon[1] == f"`{MpcSettings().horizon}`"
    rule = next(m for m in get_type_hints(MpcSettings, include_extras=True)["horizon"].__metadata__ if isinstance(m, Range))
    assert horizon[2] == f"`{rule.ge:g} .. {rule.le:g}`"
    assert daemon["vehicle.altitude_m"][2] == "`> 0 and <= 500`"
    assert daemon["team.faults.rx.loss_pct"][2] == "`0 .. 100`"
    assert daemon["vehicle.autopilot"][0] == r"one of `detect` \| `px4` \| `ardupilot`"
    assert daemon["gcs.url"][:2] == ["a string, or null", "`null`"]
    assert scenario["vehicles"][:2] == ["a list of mappings", "required"]
    assert scenario["vehicles[].sysid"][1:3] == ["required", "`1 .. 255`"]
    # a section's default_factory that differs from its fields' own defaults
    assert f"`{NETWORKED_REQUIREMENTS.radius_tol_m!r}` when `swarm_requirements` is left out" in \
        scenario["swarm_requirements.radius_tol_m"][1]
    # a trailing comment, the comment lines above a field, a base class's field (the emulator's file)
    assert control["control.slots.gain_per_s"][3] == "rate correction per radian of slot error [1/s]"
    assert control["control.min_radius_m"][3].startswith("Below this radius the polar angle is too ill-conditioned")
    assert "Kp of the position loop" in page["Emulator"]["sim_vehicle.cascaded.position_p_per_s"][3]


def test_every_default_on_the_page_reads_back_as_the_codes():
    checked = 0
    for kind in ref.KINDS:
        for row in (r for s in ref.sections(kind) for r in s.rows if r.value):
            (code,) = row.value
            value = yaml.safe_load(row.default.split("`")[1])  # as a user would copy it into a file
            assert value == (list(code) if isinstance(code, tuple) else code), (kind.title, row.key, row.default)
            checked += 1
    assert checked > 200


def _model_text(gain: float) -> str:
    return yaml.safe_dump({"model": {axis: {"a1_per_s": 1.0, "a0_per_s2": 1.0, "b_per_s2": gain} for axis in ("north", "east")}})


@pytest.mark.parametrize("kind", ["daemon", "emulator", "scenario"])
def test_the_files_the_reference_says_a_loader_falls_back_to_are_the_ones_it_reads(tmp_path, kind):
    from companion.config import load_companion
    from companion.lab.scenario import _ScenarioFile, load_scenario
    from sim_vehicle.config import _SimVehicleFile, load_sim_vehicle

    if kind == "daemon":
        cfg, text, root, load = tmp_path / "companion.yaml", "{}\n", ref._CompanionFile, load_companion
    elif kind == "emulator":
        cfg, text, root, load = tmp_path / "sim.yaml", "sim_vehicle: {}\n", _SimVehicleFile, load_sim_vehicle
    else:
        cfg, root, load = tmp_path / "scenarios" / "s.yaml", _ScenarioFile, load_scenario
        text = yaml.safe_dump({"name": "s", "vehicles": [{"sysid": 1, "start": {"radius_m": 2.0, "angle_deg": 0}}]})
    cfg.parent.mkdir(exist_ok=True)
    cfg.write_text(text)
    refs = {name: r for (cls, name), r in ref.REFS.items() if cls is root and r.default is not None}
    assert refs
    for name, r in refs.items():
        target = cfg.parent / r.default
        target.write_text(_model_text(0.77) if r.kind is ref.MODEL else "control: {formation_law: ring, formation_gain: 0.33}\n")
    loaded = load(cfg)
    for name, r in refs.items():
        value = getattr(loaded, name)
        if r.kind is ref.MODEL:
            assert value.north.b_per_s2 == 0.77, f"{kind}: {name} is not read from {r.default}"
        else:
            assert (value.formation_law, value.formation_gain) == ("ring", 0.33), f"{kind}: {name} is not read from {r.default}"


def test_every_field_of_every_root_is_documented_once_per_place():
    for kind in ref.KINDS:
        keys = [row.key for s in ref.sections(kind) for row in s.rows]
        assert len(keys) == len(set(keys)), kind.title
        top = {k.split(".")[0].removesuffix("[]") for k in keys}
        expected = {kind.section} if kind.section else {f.name for f in dataclasses.fields(kind.root)}
        assert top == expected, kind.title


def test_page_is_plain_markdown_without_machine_paths():
    text = ref.PAGE.read_text(encoding="utf-8")
    assert str(Path.home()) not in text and str(REPO) not in text
    assert "](" not in text.replace("](#", "")  # links only to this page's own headings
    for line in text.splitlines():
        if line.startswith("|"):
            assert len(_CELL_BORDER.split(line)) == 7, line  # five cells: every | in a cell escaped
