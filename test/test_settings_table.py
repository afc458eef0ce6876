"""The table of MPPI knobs (core/settings.py): every place that defines, validates, declares, forwards,
packs or documents a knob agrees with its row."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import re

import numpy as np
import pytest
import yaml

from mppi_guidance_ros.core import settings
from mppi_guidance_ros.core.validation import ConfigError
from mppi_guidance_ros.core.cost_to_go import PEAK_ONLY, CostToGoSettings
from mppi_guidance_ros.core.costs import PRESET_COMPLETION, CostModel, cost_from_config
from mppi_guidance_ros.core.mppi import KERNEL_FEATURES, MPPI, MPPIConfig, missing_features
from mppi_guidance_ros.core.path import Path, TargetState
from mppi_guidance_ros.core.scenario import parse_scenario

REPO = os.path.join(os.path.dirname(__file__), "..")
V, R_LA = 10.0, 5.0
ROWS = settings.SETTINGS
# The knobs the fused packers do not see, and what reads them instead.
HOST_SIDE = {
    ("mppi", "iterations"): "MPPI.command runs the iterations",
    ("mppi", "warmup_iterations"): "MPPI.command runs the iterations",
    ("mppi", "rewarm_wind"): "MPPI decides the warm-up (warm_step)",
    ("mppi", "savgol_window"): "MPPI smooths the plan after the update (core/smoothing.py)",
    ("mppi", "savgol_order"): "MPPI smooths the plan after the update (core/smoothing.py)",
    **{("cost_to_go", s.name): "the ValueProvider computes the grid with it" for s in settings.rows("cost_to_go")
       if s.name != "peak_substeps"},
}


def _other(s: settings.Setting):
    """A valid value of ``s`` other than its default (and, for a choice, the node's)."""
    special = {("cost_to_go", "heading_cell"): 10.0, ("cost_to_go", "max_cells"): 2_000_000,
               ("cost_to_go", "stall_policy"): 3.0, ("mppi", "control_dt"): 0.1, ("mppi", "savgol_window"): 5}
    if (s.group, s.name) in special:
        return special[s.group, s.name]
    if s.type is bool:
        return not s.default
    if s.type is str:   # (neither the core's default nor the node's)
        return [c for c in s.choices if c not in (s.default, s.node_value)][-1]
    if s.type is tuple:
        return (1.0, 2.0, 3.0)
    if s.type is int:
        return s.default + 1
    v = s.default * 1.5 if s.default > 0 else min(s.hi, 1.0) / 2
    assert s.lo <= v <= s.hi
    return v


def _node_values(**over) -> dict:
    from mppi_guidance_ros.nodes.mppi_controller import mppi_specs  # noqa: PLC0415

    v = {p.name: p.default for p in mppi_specs()}
    v.update(over)
    return v


def _node_cost(v: dict) -> CostModel:
    from mppi_guidance_ros.nodes.mppi_controller import cost_config  # noqa: PLC0415

    return cost_from_config(cost_config(v), V, R_LA, v["cost.gain"])


def _all_terms() -> dict:
    """Node parameter values with every weight, a keep-out zone and the cost-to-go term on."""
    v = {s.node: 1.0 for s in settings.rows("cost") if s.type is float}
    return _node_values(**v, **{"cost.type": "weights", "cost.keep_out.zones": [30.0, 30.0, 2.0]})


# ---------------------------------------------------------------------------------------- the dataclasses
@pytest.mark.parametrize("cls, group", [(MPPIConfig, "mppi"), (CostToGoSettings, "cost_to_go")])
def test_every_field_has_a_row_and_every_row_a_field_with_its_default(cls, group):
    fields = dataclasses.fields(cls)
    assert [f.name for f in fields] == [s.attr for s in settings.rows(group)]
    assert {f.name: f.default for f in fields} == {s.attr: s.default for s in settings.rows(group)}
    assert dataclasses.asdict(cls()) == {s.attr: s.default for s in settings.rows(group)}


def test_from_dict_takes_every_rows_key_and_refuses_others():
    over = {s.name: _other(s) for s in settings.rows("mppi")}
    over["horizon"] = 30   # room for the prefixes
    cfg = MPPIConfig.from_dict(over)
    assert cfg.to_dict() == over and MPPIConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match=r"mppi: unknown key\(s\) 'lambda_'"):
        MPPIConfig.from_dict({"lambda_": 1.0})
    ctg = {s.name: _other(s) for s in settings.rows("cost_to_go")}
    st = CostToGoSettings.from_dict(ctg, "cost_to_go")
    assert st.to_dict() == ctg and set(CostToGoSettings.KEYS) == {"weight"} | set(ctg)


def _beyond(s: settings.Setting):
    return s.hi * 2 + 1 if s.hi > 0 else s.hi + 1


@pytest.mark.parametrize("s", [s for s in ROWS if s.lo is not None], ids=lambda s: f"{s.group}.{s.name}")
def test_a_value_beyond_its_bounds_is_refused_naming_the_field_and_the_value(s):
    bad = _beyond(s) if s.type is not tuple else [0.0, 0.0, 3e7]
    shown = re.escape(repr(bad if s.type is not tuple else bad[2]))
    if s.group == "mppi":
        with pytest.raises(ConfigError, match=rf"^mppi\.{s.name}: {shown} is outside \["):
            MPPIConfig.from_dict({s.name: bad})
    elif s.group == "cost_to_go":
        with pytest.raises(ConfigError, match=rf"^cost_to_go\.{s.name}: {shown} is outside \["):
            CostToGoSettings.from_dict({s.name: bad}, "cost_to_go")
    else:   # the scenario loader bounds the cost's knobs (cost_from_config only refuses negative weights)
        head, _, sub = s.key.partition(".")
        mapping = {"cost": "weights", "path_distance": 1.0}
        if sub:
            mapping[head] = {"zones": [[0.0, 0.0, 1.0]]} if head == "keep_out" else {"weight": 1.0}
            mapping[head][sub] = [bad] if s.type is tuple else bad
        else:
            mapping[head] = bad
        data = {"name": "t", "duration": 1.0, "sim_dt": 0.01, "airspeed": V, "look_ahead": R_LA,
                "waypoints": [[0.0, 0.0], [50.0, 0.0]], "runs": [{"name": "m", "mppi": {"cost": mapping}}]}
        where = re.escape(f"runs[0].mppi.cost.{s.key}")
        with pytest.raises(ConfigError, match=rf"{where}(\[\d+\])*: {shown} is outside \["):
            parse_scenario(data)


def test_a_value_of_the_wrong_type_is_refused_naming_the_field():
    with pytest.raises(ConfigError, match=r"mppi.saturated_samples: must be true or false, got 1"):
        MPPIConfig.from_dict({"saturated_samples": 1})
    with pytest.raises(ConfigError, match=r"mppi.samples: expected an integer, got 10.0"):
        MPPIConfig.from_dict({"samples": 10.0})
    with pytest.raises(ConfigError, match=r"mppi.noise_sigma: must be finite, got inf"):
        MPPIConfig.from_dict({"noise_sigma": math.inf})
    with pytest.raises(ConfigError, match=r"cost_to_go.max_cells: expected an integer, got 1500.5"):
        CostToGoSettings.from_dict({"max_cells": 1500.5}, "cost_to_go")
    assert CostToGoSettings.from_dict({"max_cells": 2.0e6}, "cost_to_go").max_cells == 2_000_000


# ---------------------------------------------------------------------------------------- the cost's knobs
def test_cost_rows_are_cost_model_attributes_with_the_core_mappings_defaults():
    """A cost row's default is what the core's cost mapping gives for its key left out (a nested key with
    its mapping present); the pursuit gain's is the scenario's."""
    for s in settings.rows("cost"):
        head, _, sub = s.key.partition(".")
        mapping = {"cost": "weights", "control_effort" if s.name != "control_effort" else "path_distance": 1.0}
        if sub and not s.gate and sub != "weight":
            mapping[head] = {"zones": [[0.0, 0.0, 1.0]]} if head == "keep_out" else {"weight": 1.0}
        cm = cost_from_config(mapping, V, R_LA, 2.0)
        got = getattr(cm, s.attr)
        if s.name == "completion":   # preset: the preset's rule
            assert s.default == "preset" and got == PRESET_COMPLETION["weights"]
            assert cost_from_config("robust", V, R_LA, 2.0).completion == PRESET_COMPLETION["robust"] == "hold"
        elif s.name != "gain":
            assert (list(got) if s.type is tuple else got) == (list(s.default) if s.type is tuple else s.default), \
                s.name
    data = {"name": "t", "duration": 1.0, "sim_dt": 0.01, "airspeed": V, "look_ahead": R_LA,
            "waypoints": [[0.0, 0.0], [50.0, 0.0]], "runs": [{"name": "m"}]}
    assert parse_scenario(data).runs[0].cost.pursuit_gain == settings.row("cost", "gain").default
    assert all(hasattr(CostModel(), s.attr) for s in settings.rows("cost"))


@pytest.mark.parametrize("engine", ["kernel", "jit"])
def test_the_fused_kernels_feature_sets_agree_with_the_rows(engine):
    """A cost row the fused kernel refuses is a feature it lacks, and every other row's term it has."""
    assert set(KERNEL_FEATURES) == {"kernel", "jit"}
    for s in settings.rows("cost") + settings.rows("cost_to_go"):
        v = _node_values(**{"cost.type": "weights", "cost.path_distance": 1.0})
        head = s.key.partition(".")[0]
        for r in settings.rows("cost"):   # the knob's term on: its mapping's weight
            if r.key == f"{head}.weight":
                v[r.node] = 1.0
        if s.node is not None:
            v[s.node] = _other(s)
        refused = engine in dict(s.refused)
        assert bool(missing_features(_node_cost(v), engine)) == refused, (engine, s.name)


# ---------------------------------------------------------------------------------------- the node
def test_every_node_parameter_of_a_knob_is_its_row():
    pytest.importorskip("rclpy")
    from mppi_guidance_ros.nodes.mppi_controller import MPPI_KEYS, mppi_specs  # noqa: PLC0415
    from mppi_guidance_ros.nodes.params import check_value  # noqa: PLC0415

    specs = {p.name: p for p in mppi_specs()}
    node_rows = {s.node: s for s in settings.node_rows()}
    assert set(MPPI_KEYS) == {s.name for s in settings.rows("mppi")} <= set(specs)
    # no knob declared by hand: every cost.* parameter is a row's
    assert {n for n in specs if n.startswith("cost.")} == {n for n in node_rows if n.startswith("cost.")}
    for name, s in node_rows.items():
        p = specs[name]
        assert p.default == (list(s.node_value) if s.type is tuple else s.node_value), name
        assert (p.unit, p.lo, p.hi, p.read_only, p.description) == (s.unit, s.lo, s.hi, s.read_only,
                                                                    s.description), name
        assert tuple(p.choices or ()) == s.choices, name
        if s.lo is not None and s.type is not tuple:
            assert check_value(p, s.type(_beyond(s))).startswith(f"{name}: "), name
        if s.node_value != s.default:
            assert s.note, f"{name}: the node's default differs from the core's: the row must say why"
    for s in ROWS:
        assert s.node is not None or s.note, f"{s.name}: no node parameter: the row must say why"


def test_ros_engine_forwards_every_cost_setting_and_the_node_flies_the_runs_cost():
    """Every cost and cost-to-go row with a node parameter travels with a run (none falls back to the node's
    default), and the node rebuilds the run's cost from them; the grid's lockstep delay has no parameter."""
    pytest.importorskip("rclpy")
    from mppi_guidance_ros.ros_engine import cost_parameters  # noqa: PLC0415

    ctg = {s.name: _other(s) for s in settings.rows("cost_to_go")}
    runs = [cost_from_config({"cost": "wind_track", "cost_to_go": {"weight": 3.0, **ctg}}, V, R_LA, 1.5),
            _node_cost({**_all_terms(), **{s.node: _other(s) for s in settings.node_rows()
                                           if s.group != "mppi" and s.type is not float}, "cost.type": "weights"}),
            cost_from_config({"cost": "pursuit", "gain": 1.5}, V, R_LA, 2.0),
            cost_from_config("complex", V, R_LA, 2.0)]
    for run in runs:
        p = cost_parameters(run)
        got = _node_cost(_node_values(**p))
        want = dataclasses.replace(run, cost_to_go_settings=dataclasses.replace(
            run.cost_to_go_settings, delay=settings.row("cost_to_go", "delay").default))
        a, b = vars(got).copy(), vars(want).copy()
        assert a.pop("name") == ("weights" if b["name"] in ("robust", "wind_track") else b["name"])
        b.pop("name")
        assert a == b, run.name
    p = cost_parameters(runs[0])
    for s in settings.rows("cost_to_go"):
        if s.node is not None:
            assert p[s.node] == ctg[s.name] and type(p[s.node]) is s.type, s.name
    assert settings.row("cost_to_go", "delay").node is None


# ---------------------------------------------------------------------------------------- the batched engines
def test_every_engine_flies_every_row_and_a_refusal_would_be_named(tmp_path, monkeypatch):
    from mppi_guidance_ros.core.campaign import parse_campaign  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign import spec as spec_mod  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.planner import run_solvers  # noqa: PLC0415
    from mppi_guidance_ros.core.campaign.spec import MPPI_KEYS, batched_refusal  # noqa: PLC0415

    for engine in settings.ENGINES:
        assert all(settings.refused_by(engine, g) == {} for g in ("mppi", "cost", "cost_to_go")), engine
    # what a campaign varies per flight are rows the batched engines fly
    assert all(k in settings.keys("mppi") and {"batched_cpu", "batched_cuda"} <= set(settings.row("mppi", k).engines)
               for k in MPPI_KEYS)
    with open(os.path.join(REPO, "config", "scenarios", "line_pursuit.yaml"), encoding="utf-8") as fh:
        base = yaml.safe_load(fh)
    for s in settings.rows("mppi"):
        data = copy.deepcopy(base)
        data["runs"] = [{"name": "m", "controller": "mppi", "mppi": {s.name: _other(s)}}]
        f = tmp_path / f"{s.name}.yaml"
        f.write_text(yaml.safe_dump(data))
        spec = parse_campaign({"scenario": str(f), "flights": 1, "runs": ["m"]})
        for engine, solver in (("batched_cpu", "cpu"), ("batched_cuda", "cuda")):
            assert batched_refusal(spec.runs[0], engine) is None
            assert run_solvers(spec, solver, solver)[0] == {"m": solver}
    # a row an engine refused would be refused by name, and auto would fly it on the per-flight engine
    monkeypatch.setattr(spec_mod, "refused_values", lambda obj, engine: {"horizon": "a reason"}
                        if engine == "batched_cuda" else {})
    with pytest.raises(ConfigError, match=r"solver: 'cuda' cannot fly run 'm' sets mppi.horizon .*, which the CUDA "
                                          r"batched engine does not fly \(a reason\)"):
        run_solvers(spec, "cuda", "cuda")
    assert run_solvers(spec, "auto", "cuda")[0] == {"m": "runner"} and run_solvers(spec, "auto", "cpu")[0] == {"m": "cpu"}


# ---------------------------------------------------------------------------------------- the fused packers
def _packed(m, engine):
    if engine == "jit":
        from mppi_guidance_ros.core.mppi_jit import build_parameters  # noqa: PLC0415

        fp, ip, geo = build_parameters(m, (1.0, 2.0, 0.3), TargetState(0, 3.0), (1.0, -0.5), 0)
        return fp.tobytes() + ip.tobytes() + geo.tobytes()
    from mppi_guidance_ros.core.fused_params import build_parameters  # noqa: PLC0415

    prm, geo = build_parameters(m)
    return prm.tobytes() + geo.tobytes()


@pytest.mark.parametrize("engine", ["jit", "kernel"])
def test_the_fused_packers_read_every_row_their_engine_flies(engine):
    """Changing a knob the engine flies changes what its packer hands the kernel (unless the host reads it:
    HOST_SIDE); a knob the engine refuses leaves it unchanged."""
    pytest.importorskip("rclpy")
    path = Path(np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 30.0]]))

    def packed(cfg, v):
        m = MPPI(cfg, _node_cost(v), path, V, R_LA, device="cpu", backend="array")
        m.value_grid = PEAK_ONLY   # the term's weight is packed with a grid (PEAK_ONLY: the peak alone)
        try:
            return _packed(m, engine)
        finally:
            m.close()

    base_cfg, base_v = MPPIConfig(samples=64), _all_terms()
    ref = packed(base_cfg, base_v)
    for s in ROWS:
        if s.group == "mppi":
            got = packed(dataclasses.replace(base_cfg, **{s.attr: _other(s)}), base_v)
        elif s.node is None:
            assert (s.group, s.name) in HOST_SIDE, s.name
            continue
        else:
            got = packed(base_cfg, {**base_v, s.node: _other(s)})
        if (s.group, s.name) in HOST_SIDE or engine in dict(s.refused):
            assert got == ref, f"{engine} packs {s.name}, which HOST_SIDE or its row says it does not fly"
        else:
            assert got != ref, f"{engine}'s packer ignores {s.name}"


# ---------------------------------------------------------------------------------------- docs/NODES.md
def _number(t: str):
    t = t.strip()
    if "^" in t:
        b, e = t.split("^")
        return float(b) ** float(e)
    return float(t)


def _nodes_md_rows() -> dict:
    """``{parameter: (default cell, unit cell, range cell, index, count)}`` of the mppi_controller table."""
    with open(os.path.join(REPO, "docs", "NODES.md"), encoding="utf-8") as fh:
        text = fh.read()
    section = text.split("\n## mppi_controller\n", 1)[1].split("\n## ", 1)[0]
    out = {}
    for line in section.splitlines():
        if not line.startswith("| `"):
            continue
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        names = re.findall(r"`([^`]+)`", cells[0])
        for i, n in enumerate(names):
            out[n] = (cells[1], cells[2], cells[3], i, len(names))
    return out


def _pick(cell: str, i: int, n: int) -> str:
    """The ``i``-th of ``n`` comma-separated values of a cell (the cell itself when it holds one)."""
    head = re.sub(r"\s*\(.*\)\s*$", "", cell)
    parts = [p.strip() for p in head.split(",")] if n > 1 else [head.strip()]
    return parts[i] if len(parts) == n else parts[0]


def test_nodes_md_parameter_table_lists_every_row_with_its_default_unit_and_range():
    doc = _nodes_md_rows()
    for s in settings.node_rows():
        assert s.node in doc, f"docs/NODES.md, mppi_controller: no row for {s.node}"
        default, unit, rng, i, n = doc[s.node]
        d = _pick(default, i, n)
        want = s.node_value
        if s.type is bool:
            assert d == str(want).lower(), s.node
        elif s.type is str:
            assert d == want, s.node
        elif s.type is tuple:
            assert d == "[]" and want == (), s.node
        else:
            assert _number(d) == want, (s.node, d)
        assert _pick(unit, i, n) in ({s.unit} if s.unit else {"-", ""}), (s.node, unit)
        if s.choices:
            assert all(re.search(rf"\b{c}\b", rng) for c in s.choices), (s.node, rng)
        elif s.lo is not None:
            ranges = re.findall(r"\[([-+0-9.e^]+), ([-+0-9.e^]+)\]", rng)
            lo, hi = ranges[i] if len(ranges) == n else ranges[0]
            assert (_number(lo), _number(hi)) == (s.lo, s.hi), (s.node, rng)
        else:
            assert rng == "bool", (s.node, rng)
