"""Grid expansion: a study's ``[[cases]]`` groups into :class:`StudyCase` rows, its
``[[controllers]]`` sweeps into :class:`ControllerEntry` rows, and the bound on its tasks.

A controller entry whose settings hold lists is a sweep: one entry per combination of their
values, labelled ``"LABEL key=value"`` (:func:`setting_texts`). A group is a Cartesian product, in
this order (the order of the cases, and so of the tasks and the rows): gust ratios, widths, pitch
axes, gusts, truths (the product of the truth lists, by sorted name), hardware (the product of the
hardware keys, in the order of :data:`gustctl.hardware.FIELDS`) and seeds. The tasks a study can
plan are counted from the groups before any case is made (:func:`task_bound`), so that a grid
too large to run is refused at once.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..hardware import FIELDS as HARDWARE_FIELDS
from ..hardware import Hardware
from ..params import TRUTH_PARAMETERS
from ..requirement import Requirement
from . import owners
from .values import ControllerEntry, StudyCase, realised_gust

if TYPE_CHECKING:
    from .schema import Checker

__all__ = ["MAX_TASKS", "Defaults", "Group", "controllers", "group", "task_bound", "cases", "setting_texts"]

#: Default upper limit on the tasks of one study (raise it with ``max_tasks``, ``--max-tasks``):
#: above it a grid is almost always a typo, and would plan and run for hours.
MAX_TASKS = 20_000
#: Combinations of swept controller settings checked at load (each swept value is always checked).
COMBOS_CHECKED = 64
#: The rows every case has, by label: no controller entry may take their labels.
REFERENCE_ROWS = {"none": "the uncontrolled wing", "optimal": "the optimum"}
_UNIQUE_LABEL = ("labels must be unique, and an entry without one is labelled by its name: give each "
                 "[[controllers]] entry a label of its own")
_SHARED_CASE = ("two [[cases]] groups of one label score a case they share twice: give them distinct labels, "
                "or leave the case out of one")


@dataclass(frozen=True)
class Defaults:
    """What a group takes from its study: the design model, the defaults of its pitch axes and
    sample rate, the requirement (a group's own replaces the keys it gives) and the controllers."""

    preset: str
    overrides: dict[str, Any]
    pitch_axis: float
    sample_rate: float | str
    requirement: Requirement
    controllers: tuple[ControllerEntry, ...]


@dataclass(frozen=True)
class Group:
    """One ``[[cases]]`` group, read and checked: the lists whose product are its cases.

    ``hardware`` is already the product of its hardware keys, ``truths`` of its truth lists (``[()]``:
    the design model flies), ``controllers`` the labels it runs, ``rate_key`` the key its sample
    rate comes from (its own, or the study's ``sample_rate``).
    """

    label: str
    gust_ratios: list[float]
    gust_widths: list[float]
    pitch_axes: list[float]
    gusts: list[str]
    seeds: list[int]
    hardware: list[Hardware]
    controllers: tuple[str, ...]
    truths: list[tuple[tuple[str, float], ...]]
    requirement: Requirement
    rate_key: str


# ---- controllers ------------------------------------------------------------------------------
def controllers(ck: Checker, entries: list[dict[str, Any]], max_tasks: int | None) -> list[ControllerEntry]:
    """The study's controllers, each ``[[controllers]]`` entry (as the schema read it) expanded into
    one per combination of its swept settings; labels unique, none a reference row's."""
    out: list[ControllerEntry] = []
    origins: list[tuple[str, str]] = []             # (where each label comes from, the label)
    for i, entry in enumerate(entries):
        out.extend(_sweep(ck, f"controllers[{i}]", entry, len(out), max_tasks, origins))
    ck.distinct_items(origins, [c.label for c in out], _UNIQUE_LABEL, name_first=True)
    for where, label in origins:
        if label in REFERENCE_ROWS:
            ck.refuse(where, f"label {label!r} names a reference row ({REFERENCE_ROWS[label]}), always computed; "
                             "do not list it, or give the entry another label")
    return out


def _sweep(ck: Checker, key: str, entry: dict[str, Any], n_before: int, max_tasks: int | None,
           origins: list[tuple[str, str]]) -> list[ControllerEntry]:
    """One entry's controllers, after ``n_before`` others: each swept value built by the controller
    (with the first of the other sweeps), and the first :data:`COMBOS_CHECKED` of the study's
    combinations; ``origins`` gets where each label comes from."""
    name = entry["name"]
    cls = owners.controller_class(ck, f"{key}.name", name)
    settings = {k: v for k, v in entry.items() if k not in ("name", "label")}
    owners.check_settings(ck, key, cls, settings)
    group_label = name if entry["label"] is None else entry["label"]
    swept = {k: v for k, v in settings.items() if isinstance(v, list)}
    fixed = {k: v for k, v in settings.items() if not isinstance(v, list)}
    n_combos = math.prod(len(v) for v in swept.values())
    if max_tasks is not None and n_before + n_combos > max_tasks:
        ck.refuse(key, f"the sweep has {n_before + n_combos} controller settings, each at least one task per "
                       f"case, above the limit of {max_tasks} tasks; shrink the sweep or raise the limit "
                       "(gustctl run --max-tasks N)")
    for k, v in swept.items():          # each swept value checked once, by the controller itself
        for j, x in enumerate(v):
            owners.build(ck, f"{key}.{k}[{j}]", "invalid setting", cls,
                         {**{f: w[0] for f, w in swept.items()}, **fixed, k: x})
    texts = {k: setting_texts(v) for k, v in swept.items()}
    origin = f"{key}.name" if entry["label"] is None else f"{key}.label"     # unlabelled: its name labels it
    out = []
    for combo in itertools.product(*(range(len(v)) for v in swept.values())):
        sweep = {k: swept[k][j] for k, j in zip(swept, combo)}
        words = " ".join(f"{k}={texts[k][j]}" for k, j in zip(swept, combo))
        label = f"{group_label} {words}" if sweep else group_label
        origins.append((f"{origin} with {words}" if sweep else origin, label))
        spec = ControllerEntry(label=label, name=name, settings={**fixed, **sweep}, sweep=sweep, group=group_label)
        if n_before + len(out) < COMBOS_CHECKED:      # each value was checked above; combinations, a few
            owners.build(ck, key, "invalid settings", cls, spec.settings)
        out.append(spec)
    return out


def setting_texts(values: list[Any]) -> list[str]:
    """How each value of a swept setting reads in its label: a number to 6 significant digits, or
    to as many more (up to 17) as it takes for the sweep's values to read differently
    (``gain = [1000000, 1000001]``: ``gain=1000000``, ``gain=1000001``, not ``gain=1e+06`` twice)."""
    for digits in range(6, 18):
        texts = [f"{v:.{digits}g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else f"{v}"
                 for v in values]
        if len(set(texts)) == len(texts):
            break
    return texts


# ---- case groups ------------------------------------------------------------------------------
def group(ck: Checker, i: int, values: dict[str, Any], study: Defaults, checked_axes: set[float]) -> Group:
    """The ``i``-th ``[[cases]]`` group (its ``values`` as the schema read them), with what it takes
    from the study, each value checked by its owner; ``checked_axes``: the pitch axes the preset has
    taken already."""
    key = f"cases[{i}]"
    owners.check_gusts(ck, f"{key}.gusts", values["gusts"])
    hardware = _hardware(ck, key, values, study.sample_rate)
    truth = values["truth"]
    truths = [tuple(zip(truth, combo)) for combo in itertools.product(*truth.values())]
    requirement = study.requirement if values["requirement"] is None else \
        owners.requirement(ck, f"{key}.requirement", values["requirement"], study.requirement)
    run_labels = _run_labels(ck, key, values["controllers"], study.controllers)
    axes = [study.pitch_axis] if values["pitch_axes"] is None else values["pitch_axes"]
    owners.check_design(ck, key, study.preset, study.overrides, axes, truths, checked_axes)
    return Group(label=f"group {i + 1}" if values["label"] is None else values["label"],
                 gust_ratios=values["gust_ratios"], gust_widths=values["gust_widths"], pitch_axes=axes,
                 gusts=values["gusts"], seeds=values["seeds"], hardware=hardware, controllers=run_labels,
                 truths=truths, requirement=requirement,
                 rate_key="sample_rate" if values["sample_rate"] is None else f"{key}.sample_rate")


def _hardware(ck: Checker, key: str, values: dict[str, Any], default_rate: float | str) -> list[Hardware]:
    """A group's hardware: every combination of its hardware keys (one per field of
    :data:`gustctl.hardware.FIELDS`, each a list), as its owner, :class:`Hardware`, takes them."""
    lists = {f.name: values[f.name] for f in HARDWARE_FIELDS}
    if lists["sample_rate"] is None:
        lists["sample_rate"] = [default_rate]
    return [ck.owner(key, Hardware, **dict(zip(lists, combo))) for combo in itertools.product(*lists.values())]


def _run_labels(ck: Checker, key: str, chosen: list[str] | None, entries: tuple[ControllerEntry, ...]) \
        -> tuple[str, ...]:
    """The labels of the controllers a group runs: ``chosen`` names labels or entries' labels
    (``None``: all; ``[]``: none, only the references)."""
    labels = [c.label for c in entries]
    if chosen is None:
        return tuple(labels)
    known = set(labels) | {c.group for c in entries}
    for j, label in enumerate(chosen):
        if label not in known:
            ck.fail(f"{key}.controllers[{j}]", f"a controller label ({', '.join(labels) or 'none defined'})", label)
    return tuple(c.label for c in entries if c.label in chosen or c.group in chosen)


def task_bound(ck: Checker, groups: list[Group], max_tasks: int | None) -> int:
    """An upper bound on the tasks of the groups (refused above ``max_tasks``), before any case is made.

    Each plant has its optimum and its uncontrolled run; with controllers to run, each of them has a
    run and its end-state bound per hardware and seed, and each hardware a requirement optimum and
    a frontier (hardware that differs only in noise and delay shares them).
    """
    bound = 0
    for g in groups:
        n_plants = len(g.gust_ratios) * len(g.gust_widths) * len(g.pitch_axes) * len(g.gusts) * len(g.truths) * (
            len(g.seeds) if any(realised_gust(gname, 0) != gname for gname in g.gusts) else 1)
        n_optima = len({h.optimum_part() for h in g.hardware})
        bound += n_plants * (2 + (len(g.hardware) * len(g.seeds) * 2 * len(g.controllers) + 2 * n_optima
                                  if g.controllers else 0))
    if max_tasks is not None and bound > max_tasks:
        ck.refuse("cases", f"the study has up to {bound} tasks, above the limit of {max_tasks}; shrink the grid "
                           "or raise the limit (gustctl run --max-tasks N)")
    return bound


def cases(ck: Checker, groups: list[Group]) -> tuple[list[StudyCase], tuple[str, ...]]:
    """The cases of the groups, in order, and the truth parameters any of them mismatches (in
    :data:`~gustctl.params.TRUTH_PARAMETERS` order). Groups of one label may not share a run."""
    out: list[StudyCase] = []
    mismatched: set[str] = set()
    labels = [g.label for g in groups]
    runs: list[tuple[str, str]] = []              # the runs of groups that share a label: none may repeat
    run_ids: list[tuple] = []
    for i, g in enumerate(groups):
        shared = labels.count(g.label) > 1
        for gr, w, xc, gname, truth, hw, seed in itertools.product(g.gust_ratios, g.gust_widths, g.pitch_axes,
                                                                  g.gusts, g.truths, g.hardware, g.seeds):
            real = realised_gust(gname, seed)
            mismatched.update(n for n, _ in truth)
            case = StudyCase(group=g.label, gust_ratio=gr, gust_width=w, pitch_axis=xc, gust=gname, seed=seed,
                             controllers=g.controllers, hardware=hw, realisation="" if real == gname else real,
                             truth=truth, requirement=g.requirement.at_resolution(hw))
            out.append(case)
            for label in g.controllers if shared else ():
                runs.append((f"cases[{i}]", f"{case.case_id}, {hw.label()}, seed {seed}: {label}"))
                run_ids.append((g.label, case.case_id, hw.key, seed, case.requirement.key, label))
    ck.distinct_items(runs, run_ids, _SHARED_CASE, name_first=True)
    return out, tuple(n for n in TRUTH_PARAMETERS if n in mismatched)
