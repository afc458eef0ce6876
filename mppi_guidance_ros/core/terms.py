"""The cost terms, one row each: what a term reads, what it needs, which engines fly it and how the
fused CUDA kernel receives it.

A cost term's scalar body lives once per engine layout: vectorised in :meth:`CostModel.stage`
(the array path, the reference: NumPy or CuPy, float64), in the jit's lane loop
(``core/jit/rollout.py``) and in the kernel's ``stage_cost`` (``core/kernels/mppi_fused.cu``).
This table is what ties them together:

* ``engines``: the engines that fly the term. :data:`~mppi_guidance_ros.core.mppi.KERNEL_FEATURES`
  is derived from it, so an engine never evaluates a cost with a term silently dropped: a term an
  engine lacks runs on the array path (backend ``auto``) or is refused by name.
* ``example``: a cost configuration that turns the term on (with as little else as the term
  needs). The engines' equality tests (``test_jit_backend.py``, ``test_gpu_backend.py``) fly every
  row's example on every engine that claims it against the array path, so a new row is tested on
  every engine the moment it is added.
* ``kernel``: the fields of the kernel's ``struct Prm`` that carry the term (packed by
  :func:`kernel_fields` from the cost model) and ``bit``, its ``MPPI_T_*`` bit (the batched kernel
  compiles only the terms in use). ``test_cost_terms.py`` checks that every field is in the struct
  and read by the kernel source, and that a term's fields change with its weights.

Adding a term: its weights in :class:`~mppi_guidance_ros.core.costs.CostModel` (and a row in
``core/settings.py`` for each knob), its vectorised body in ``CostModel.stage``, a row here; then
its body in the jit and the kernel, and the engine's name in ``engines``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

ENGINES = ("array", "jit", "kernel")
_ALL = frozenset(ENGINES)


def _zero(cm) -> dict:
    return {}


@dataclass(frozen=True)
class Term:
    feature: str                     # CostModel.features() name (a variant: "heading_error:los")
    fields: tuple                    # the CostModel fields it reads
    needs: tuple                     # what its body needs of the rollout state
    example: dict                    # a cost configuration with the term on
    engines: frozenset = _ALL        # the engines that fly it
    kernel: tuple = ()               # its struct Prm fields
    pack: Callable = _zero           # cost model -> {Prm field: value} (those of ``kernel`` it sets)
    bit: int = 0                     # its MPPI_T_* bit (0: not a maskable stage term)
    note: str = ""


def _head(cm) -> dict:
    return dict(w_head=cm.heading_error, head_los=int(cm.heading_reference == "los"),
                head_sq=int(cm.heading_form == "squared"),
                head_course=int(cm.heading_reference in ("course", "track")),
                head_track=int(cm.heading_reference == "track"))


def _prog(cm) -> dict:
    return dict(w_prog=cm.progress, prog_target=int(cm.progress_reference == "target"), cost_V=cm.airspeed)


_HEAD_FIELDS = ("w_head", "head_los", "head_sq", "head_course", "head_track")


def _heading(reference: str, form: str, needs: tuple, extra: dict) -> Term:
    return Term(f"heading_error:{reference}", ("heading_error", "heading_reference", "heading_form"), needs,
                {"cost": "weights", **extra, "heading_error": {"weight": 1.0, "reference": reference, "form": form}},
                kernel=_HEAD_FIELDS + (("cost_V",) if reference in ("course", "track") else ()), pack=_head, bit=4)


TERMS: tuple[Term, ...] = (
    Term("path_distance", ("path_distance",), ("path_distance",), {"cost": "weights", "path_distance": 1.0},
         kernel=("w_path",), pack=lambda cm: dict(w_path=cm.path_distance), bit=1),
    Term("corridor", ("corridor", "corridor_width"), ("path_distance",),
         {"cost": "weights", "target_distance": 0.1, "corridor": {"weight": 20.0, "width": 0.25}},
         kernel=("w_corr", "corr_d0"), pack=lambda cm: dict(w_corr=cm.corridor, corr_d0=cm.corridor_width), bit=256),
    Term("target_distance", ("target_distance",), ("target",), {"cost": "weights", "target_distance": 1.0},
         kernel=("w_target",), pack=lambda cm: dict(w_target=cm.target_distance), bit=2),
    _heading("path", "squared", ("segment_heading",), {"target_distance": 0.3}),
    _heading("los", "abs", ("line_of_sight",), {"path_distance": 0.5}),
    _heading("course", "squared", ("ground_velocity", "segment_heading"), {"path_distance": 0.5}),
    _heading("track", "abs", ("ground_velocity", "nearest_segment"), {"target_distance": 0.3}),
    Term("pursuit_effort", ("pursuit_effort", "airspeed", "look_ahead", "pursuit_gain"), ("line_of_sight",),
         {"cost": "pursuit"}, kernel=("w_purs", "purs_scale"),
         pack=lambda cm: dict(w_purs=cm.pursuit_effort / cm.t_go if cm.pursuit_effort else 0.0,
                              purs_scale=cm.pursuit_scale), bit=8),
    Term("control_effort", ("control_effort",), ("control",),
         {"cost": "weights", "path_distance": 1.0, "control_effort": 0.01},
         kernel=("w_ctrl",), pack=lambda cm: dict(w_ctrl=cm.control_effort), bit=16),
    Term("command_rate", ("command_rate",), ("control", "previous_command"),
         {"cost": "weights", "path_distance": 1.0, "command_rate": 0.05},
         kernel=("w_rate",), pack=lambda cm: dict(w_rate=cm.command_rate), bit=512,
         note="the kernel's one-thread-per-sample layout carries the previous command (the host picks it)"),
    Term("progress", ("progress", "progress_reference", "airspeed"), ("ground_velocity", "segment_direction"),
         {"cost": "weights", "path_distance": 0.5, "progress": {"weight": 2.0, "reference": "path"}},
         kernel=("w_prog", "prog_target", "cost_V"), pack=_prog, bit=32),
    Term("progress:target", ("progress", "progress_reference", "airspeed"), ("ground_velocity", "target"),
         {"cost": "weights", "target_distance": 0.1, "progress": {"weight": 1.5, "reference": "target"}},
         kernel=("w_prog", "prog_target", "cost_V"), pack=_prog, bit=32),
    Term("keep_out", ("keep_out_penalty", "keep_out_zones"), ("zones",),
         {"cost": "weights", "path_distance": 1.0,
          "keep_out": {"penalty": 500.0, "zones": [[10, 1, 2.0], [25, 12, 3.0], [8, 4, 1.5]]}},
         kernel=("ko_pen",), pack=lambda cm: dict(ko_pen=cm.keep_out_penalty if cm.keep_out_zones else 0.0), bit=64,
         note="the zones themselves travel in the kernel's geometry block"),
    Term("terminal_weight", ("terminal_weight",), ("stage_cost",), {"cost": "pursuit", "terminal_weight": 5.0},
         kernel=("w_term",), pack=lambda cm: dict(w_term=cm.terminal_weight)),
    Term("completion:hold", ("completion",), ("completion",),
         {"cost": "pursuit", "terminal_weight": 5.0, "completion": "hold"},
         kernel=("hold",), pack=lambda cm: dict(hold=int(cm.completion == "hold"))),
    Term("cost_to_go", ("cost_to_go", "cost_to_go_settings"), ("rollout_peak", "value_grid"),
         {"cost": "robust", "cost_to_go": {"weight": 3.0}},
         kernel=("w_ctg", "g_sub"), bit=128,
         note="packed with its grid (fused_params.build_parameters): the grid is the solver's, not the cost's"),
)

_BY_FEATURE = {t.feature: t for t in TERMS}
assert len(_BY_FEATURE) == len(TERMS), "one row per feature"


def term(feature: str) -> Term:
    """The row of a :meth:`CostModel.features` name."""
    return _BY_FEATURE[feature]


def engine_features(engine: str) -> frozenset:
    """The features ``engine`` flies."""
    return frozenset(t.feature for t in TERMS if engine in t.engines)


def kernel_fields(cm) -> dict:
    """The kernel's ``struct Prm`` cost fields of cost model ``cm`` (every term's ``pack``; the fields of
    a term that is off are packed too, with its zero weight)."""
    out = {}
    for t in TERMS:
        out.update(t.pack(cm))
    return out


def term_bits() -> tuple:
    """``(Prm weight field, MPPI_T_* bit)`` of every maskable term: the batched kernel compiles those whose
    weight is not zero (``fused_params.terms_mask``)."""
    seen = {}
    for t in TERMS:
        if t.bit and t.kernel:
            seen.setdefault(t.kernel[0], t.bit)
    return tuple(seen.items())


__all__ = ["ENGINES", "TERMS", "Term", "engine_features", "kernel_fields", "term", "term_bits"]
