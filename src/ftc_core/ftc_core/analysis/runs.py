"""One recorded run as arrays: read from a bag (:func:`load_run`), from the offline simulator
(:meth:`RunData.from_sim`), written back to a bag (:func:`write_run_bag`), summarised
(:func:`summary`, through :func:`ftc_core.scheme.simulation.summarize`) and compared (:func:`compare`).

No ROS import: the bag is read with :class:`ftc_core.recording.reader.BagReader`, its loop topics (plant
state, measurement, estimate, evaluation, command) aligned on their stamps by
:func:`ftc_core.recording.alignment.align_steps`.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ftc_core.graph import topics as T
from ftc_core.graph.cdr import JointStateLayout, clock_rows
from ftc_core.parameters.schema import NODES, SCHEMA, SHARED, SHARED_USE, ParameterError, parse_yaml
from ftc_core.scheme.parameter_set import ParameterSet, own_params, parse_parameters
from ftc_core.recording.alignment import align_steps
from ftc_core.recording.codec import serialize
from ftc_core.recording.reader import BagReader
from ftc_core.recording.bag_writer import BagWriter, ctrl_c_between_steps
from ftc_core.recording.foreign_writers import describe as describe_foreign_writers
from ftc_core.recording.foreign_writers import foreign_writers
from ftc_core.scheme.simulation import SimResult, summarize

__all__ = ["RunData", "load_run", "write_run_bag", "summary", "compare", "parameters_text",
           "METADATA_RECORD", "METADATA_KEY"]

#: The bag metadata record and key holding the run's parameter file text.
METADATA_RECORD = "ftc_ros"
METADATA_KEY = "parameters"
_LEGACY_KEYS = ("params_file",)

#: The loop topics a run needs (each one message per step).
LOOP = (T.PLANT_STATE, T.MEASUREMENT, T.ESTIMATE, T.EVALUATION, T.COMMAND)

# Arrays of RunData with one row per step (what alignment and compare act on).
_STEP_ARRAYS = ("t", "stamp_ns", "x", "y", "x0", "xhat", "dhat", "nn", "fault_nn", "e0", "weight_norms",
                "P", "P_th", "flag", "P_raw", "P_raw_th", "raw_flag", "u", "window", "armed")


def recorded_arm_time(params: ParameterSet | None, t: np.ndarray, armed: np.ndarray) -> float:
    """The arm time of a recorded run: the parameter when the recorded 'armed' entries agree with it
    (a run-time `ros2 param set` can make them disagree), else the first armed step."""
    param_arm = params["diagnoser"]["arm_time"] if params is not None else None
    if param_arm is not None and np.array_equal(armed, t >= param_arm):
        return float(param_arm)
    if armed.any():
        return float(t[int(np.argmax(armed))])
    return float(param_arm) if param_arm is not None else math.inf


def first_time(t: np.ndarray, flag: np.ndarray) -> float:
    """The first t where ``flag`` is set (NaN: never)."""
    return float(t[int(np.argmax(flag))]) if flag.size and flag.any() else math.nan


@dataclass
class RunData:
    """One run, K steps. Arrays are float64 unless said; n is the system order.

    ``x0`` is the output-filter state of (6); ``xhat`` is xhat_0..xhat_n; ``weight_norms`` is
    ||omega_1..n||, ||varpi||; ``P``/``P_th`` the evaluation (40) and the threshold in force at each
    step, ``flag`` the latched decision; ``P_raw``/``P_raw_th``/``raw_flag`` the comparison detector
    on y - xhat_1; ``u`` the command. ``fault_time``: first time the plant reports the fault
    (+inf: none); ``detection_time``/``raw_detection_time``: first t with the flag (NaN: none).
    """

    t: np.ndarray                  # (K,) s
    x: np.ndarray                  # (K, n) plant state
    y: np.ndarray                  # (K,) measurement
    x0: np.ndarray                 # (K,)
    xhat: np.ndarray               # (K, n+1)
    dhat: np.ndarray               # (K, n+1)
    nn: np.ndarray                 # (K, n)
    fault_nn: np.ndarray           # (K,)
    e0: np.ndarray                 # (K,)
    weight_norms: np.ndarray       # (K, n+1)
    P: np.ndarray                  # (K,)
    P_th: np.ndarray               # (K,)
    flag: np.ndarray               # (K,) bool
    P_raw: np.ndarray              # (K,)
    P_raw_th: np.ndarray           # (K,)
    raw_flag: np.ndarray           # (K,) bool
    u: np.ndarray                  # (K,)
    fault_time: float = math.inf
    detection_time: float = math.nan
    params: ParameterSet | None = None
    path: str = ""
    truncated: bool = False
    incomplete: str = ""           # why the recording does not hold the whole run ('' when it does)
    foreign_writers: dict = field(default_factory=dict)   # loop topic -> other nodes that wrote it
    # --- beyond the recorded vectors
    raw_detection_time: float = math.nan
    arm_time: float = math.inf     # decision logic armed from here (inf: never armed, unknown)
    dt: float = math.nan           # sampling period
    stamp_ns: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))   # (K,) int64
    window: np.ndarray = field(default_factory=lambda: np.empty(0))               # (K,) T of (40)
    armed: np.ndarray = field(default_factory=lambda: np.empty(0, bool))          # (K,) bool
    diverged: bool = False         # known only from the simulator (a bag does not say)
    diverged_at: float | None = None
    divergence: str = ""

    def __post_init__(self) -> None:
        K = len(self.t)
        if self.stamp_ns.size != K:
            self.stamp_ns = np.round(np.asarray(self.t, float) * 1e9).astype(np.int64)
        if self.window.size != K:
            self.window = np.full(K, np.nan)
        if self.armed.size != K:
            self.armed = np.asarray(self.t) >= self.arm_time

    @property
    def order(self) -> int:
        return self.x.shape[1]

    @property
    def steps(self) -> int:
        return len(self.t)

    @classmethod
    def from_sim(cls, result: SimResult, run: int = 0, params: ParameterSet | None = None) -> "RunData":
        """Run ``run`` of a recorded :func:`ftc_core.scheme.simulation.simulate` result."""
        s = result.series
        if "x" not in s:
            raise ValueError("SimResult has no recorded series (simulate(..., record=True))")
        t = np.asarray(s["t"], float)
        window = (np.full(len(t), params["diagnoser"]["window"]) if params is not None
                  else np.full(len(t), np.nan))
        return cls(
            t=t.copy(), x=s["x"][:, run].copy(), y=s["y"][:, run].copy(), x0=s["x0"][:, run].copy(),
            xhat=s["xhat"][:, run].copy(), dhat=s["dhat"][:, run].copy(), nn=s["nn"][:, run].copy(),
            fault_nn=s["fault_nn"][:, run].copy(), e0=s["e0"][:, run].copy(),
            weight_norms=s["weight_norms"][:, run].copy(), P=s["P"][:, run].copy(),
            P_th=np.full(len(t), float(result.threshold[run])), flag=s["flag"][:, run].astype(bool),
            P_raw=s["P_raw"][:, run].copy(), P_raw_th=np.full(len(t), float(result.raw_threshold[run])),
            raw_flag=s["raw_flag"][:, run].astype(bool), u=s["u"][:, run].copy(),
            fault_time=float(result.fault_time[run]), detection_time=float(result.detection_time[run]),
            params=params, path="", truncated=False,
            raw_detection_time=float(result.raw_detection_time[run]), arm_time=float(result.arm_time),
            dt=float(result.dt), window=window, diverged=result.diverged, diverged_at=result.diverged_at,
            divergence=result.divergence)

    def select(self, index: np.ndarray) -> "RunData":
        """A copy of the run restricted to the steps ``index`` (a slice, indices or a boolean mask);
        the scalars (fault, detection, arm time) are kept as they are."""
        kw = {f.name: getattr(self, f.name) for f in fields(self)}
        for name in _STEP_ARRAYS:
            kw[name] = np.array(np.asarray(kw[name])[index])   # a copy, also for slices
        return RunData(**kw)


# ---------------------------------------------------------------------------------------------
# Parameters <-> text


def parameters_text(params: ParameterSet) -> str:
    """The effective values of ``params`` as a ROS 2 parameter file (``ParameterSet.source`` is the
    file as loaded, without later overrides). Shared parameters go under ``/**`` when every node
    that uses them agrees, else into each node's section. ``parse_parameters(parse_yaml(text))``
    gives the same values back."""
    doc: dict[str, Any] = {SHARED: {"ros__parameters": {"use_sim_time": True}}}   # the graph runs on /clock
    own = {node: {} for node in NODES}
    for p in SCHEMA[SHARED]:
        users = [node for node in NODES if p.name in SHARED_USE[node]]
        values = [params[node][p.name] for node in users]
        if p.name == "order" or all(v == values[0] for v in values[1:]):
            doc[SHARED]["ros__parameters"][p.name] = values[0]
        else:
            for node, v in zip(users, values):
                own[node][p.name] = v
    for node in NODES:
        for p in own_params(node, params[node].get("model")):
            own[node][p.name] = params[node][p.name]
        doc[node] = {"ros__parameters": own[node]}
    for name, values in params.extra.items():
        doc[name] = {"ros__parameters": dict(values)}
    return ("# effective parameters of the run (ftc_core.analysis.runs.parameters_text)\n"
            + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100))


def recorded_parameters(reader: BagReader) -> ParameterSet | None:
    record = reader.metadata.get(METADATA_RECORD, {})
    text = next((record[k] for k in (METADATA_KEY, *_LEGACY_KEYS) if record.get(k)), None)
    if text is None:
        return None
    try:
        return parse_parameters(parse_yaml(text), text, f"{reader.path}#{METADATA_RECORD}.{METADATA_KEY}")
    except (ParameterError, yaml.YAMLError) as exc:
        warnings.warn(f"{reader.path}: ignoring the parameters in its metadata: {exc}", stacklevel=3)
        return None


# ---------------------------------------------------------------------------------------------
# Reading


def load_run(path: str | Path, allow_incomplete: bool = True) -> RunData:
    """Read a recorded run (bag directory or .mcap file) into a :class:`RunData`, the loop topics
    aligned by :func:`ftc_core.recording.alignment.align_steps`.

    Raises :class:`ftc_core.recording.reader.TopicNotFoundError` (one line naming the topic and the file) when
    a loop topic is missing, ValueError when a topic lacks an entry or no step is complete.
    Warns when steps were dropped (present on some loop topics only) and, through BagReader,
    when the file is unfinished (``truncated``). ``/ftc/plant/fault`` missing: fault_time = +inf,
    with a warning. A recording that does not hold its whole run (no completion mark, ended early,
    damaged chunks: :attr:`BagReader.completeness`) raises
    :class:`ftc_core.recording.completion.IncompleteRunError` naming it, or with ``allow_incomplete``
    warns, and the run's ``incomplete`` says why.
    """
    reader = BagReader(path)
    params = recorded_parameters(reader)
    steps = align_steps(reader, LOOP, params["observer"]["dt"] if params is not None else None)
    incomplete = reader.check_complete(allow_incomplete)    # after the read, which checked the chunks
    foreign = foreign_writers(reader.metadata, params["observer"]["loop_nodes"] if params is not None else NODES)
    if foreign:
        warnings.warn(describe_foreign_writers(reader.path, foreign), stacklevel=2)
    file, t = reader.path, steps.t
    state_names = steps.names[T.PLANT_STATE]
    n = len(state_names)
    if n == 0 or state_names != T.state_names(n):
        raise ValueError(f"{file}: topic {T.PLANT_STATE!r} entries {state_names}: expected x1..xn")
    est = steps.entries(T.ESTIMATE, T.estimate_names(n))
    ev = steps.entries(T.EVALUATION, T.EVALUATION_NAMES)
    P, P_th, flag, P_raw, P_raw_th, raw_flag, _, window, armed = (ev[:, i] for i in range(ev.shape[1]))
    flag, raw_flag, armed = flag > 0.5, raw_flag > 0.5, armed > 0.5
    return RunData(
        t=t, x=steps.values[T.PLANT_STATE], y=steps.entries(T.MEASUREMENT, T.MEASUREMENT_NAMES)[:, 0],
        x0=est[:, 0], xhat=est[:, 1:n + 2], dhat=est[:, n + 2:2 * n + 3], nn=est[:, 2 * n + 3:3 * n + 3],
        fault_nn=est[:, 3 * n + 3], e0=est[:, 3 * n + 4], weight_norms=est[:, 3 * n + 5:4 * n + 6],
        P=P, P_th=P_th, flag=flag, P_raw=P_raw, P_raw_th=P_raw_th, raw_flag=raw_flag,
        u=steps.entries(T.COMMAND, T.COMMAND_NAMES)[:, 0], fault_time=steps.fault_time,
        detection_time=first_time(t, flag), params=params, path=str(file), truncated=reader.truncated,
        incomplete=incomplete, foreign_writers=foreign,
        raw_detection_time=first_time(t, raw_flag), arm_time=recorded_arm_time(params, t, armed), dt=steps.dt,
        stamp_ns=steps.stamp_ns.copy(), window=window, armed=armed)


# ---------------------------------------------------------------------------------------------
# Writing


#: The messages of a step in a run's bag, in order; then how many steps are encoded and written at once.
_STEP = (T.CLOCK, T.PLANT_STATE, T.MEASUREMENT, T.ESTIMATE, T.EVALUATION, T.COMMAND)
_BLOCK_STEPS = 2000


def _step_pieces(begin: int, end: int, per_step: int, most: int):
    """The messages at positions [begin, end) (position = step * per_step + slot) as (k0, k1, s0, s1): slots
    s0..s1-1 of steps k0..k1-1, whole steps (at most ``most``) or the rest of one step."""
    while begin < end:
        k, slot = divmod(begin, per_step)
        if slot or end - begin < per_step:
            stop = min(end, (k + 1) * per_step)
            yield k, k + 1, slot, stop - k * per_step
        else:
            steps = min((end - begin) // per_step, most)
            yield k, k + steps, 0, per_step
            stop = begin + steps * per_step
        begin = stop


def write_run_bag(path: str | Path, run: RunData, params_text: str | None = None, *,
                  chunk_size: int = 1 << 19, compression: str | None = "zstd",
                  lockstep: bool | None = None, aside: bool = True, zstd_level: int = 1) -> Path:
    """Write ``run`` as the node graph's recorder would (the inverse of :func:`load_run`).

    ``path``: a bag directory or a ``.mcap`` file (see :class:`ftc_core.recording.bag_writer.BagWriter`).
    ``params_text``: the parameter file stored in the ``ftc_ros`` metadata record under
    ``parameters``; None: :func:`parameters_text` of ``run.params`` if set; '': none.
    Topics (names, types, entry names and QoS as in :mod:`ftc_core.graph.topics`): /clock and the five
    loop topics at every step (log time = stamp); /ftc/plant/fault (False at the first step, True
    at ``fault_time`` rounded to ns, if finite); /ftc/fault_detected (False, then True at the
    detection step). Not written: the observer-mode and controller-law strings and /diagnostics
    (RunData does not hold them). Returns the .mcap file's path. ``aside`` (default): the bag appears
    under ``path`` only once complete (an interrupted one stays ``<stem>.partial<suffix>``, marked as
    interrupted), and an existing ``path`` is refused (FileExistsError) before anything is written.
    The steps are encoded and written a block at a time (the same file as message by message);
    ``zstd_level`` 1: on these messages twice as fast as mcap's 3 and no larger.
    """
    if params_text is None:
        params_text = parameters_text(run.params) if run.params is not None else ""
    if lockstep is None:
        lockstep = run.params[NODES[0]]["lockstep"] if run.params is not None else True
    meta = {METADATA_RECORD: {METADATA_KEY: params_text}} if params_text else None
    n = run.order
    K = run.steps
    state_names = T.state_names(n)
    est_names = T.estimate_names(n)
    eval_names = list(T.EVALUATION_NAMES)
    est = np.column_stack([run.x0, run.xhat, run.dhat, run.nn, run.fault_nn, run.e0, run.weight_norms])
    ev = np.column_stack([run.P, run.P_th, run.flag, run.P_raw, run.P_raw_th, run.raw_flag, run.e0,
                          run.window, run.armed]).astype(float)
    stamps = np.asarray(run.stamp_ns, np.int64)
    fault_ns = int(round(run.fault_time * 1e9)) if math.isfinite(run.fault_time) else None
    true_msg, false_msg = serialize(T.BOOL, {"data": True}), serialize(T.BOOL, {"data": False})
    rows = [clock_rows(stamps), JointStateLayout(state_names).rows(stamps, run.x),
            JointStateLayout(T.MEASUREMENT_NAMES).rows(stamps, run.y),
            JointStateLayout(est_names).rows(stamps, est), JointStateLayout(eval_names).rows(stamps, ev),
            JointStateLayout(T.COMMAND_NAMES, "effort").rows(stamps, run.u)]
    # the fault's message goes before the clock of the first step at or after it, the detection's
    # before the command of the detection step: positions step * len(_STEP) + slot
    events = []
    if fault_ns is not None and K and fault_ns <= stamps[-1]:
        events.append((int(np.searchsorted(stamps, fault_ns)) * len(_STEP), T.PLANT_FAULT, fault_ns))
    if run.flag.any():
        k = int(np.argmax(run.flag))
        events.append((k * len(_STEP) + _STEP.index(T.COMMAND), T.FAULT_DETECTED, int(stamps[k])))

    with ctrl_c_between_steps() as step_done, BagWriter(
            path, metadata=meta, chunk_size=chunk_size, compression=compression, flush_interval=None,
            step_topic=T.PLANT_STATE, expected_steps=K, aside=aside, zstd_level=zstd_level) as w:
        for topic in T.GRAPH:
            if topic.name in (T.CLOCK, *LOOP, T.PLANT_FAULT, T.FAULT_DETECTED):
                w.add_topic(topic.name, topic.type, [T.qos_for(topic.qos, lockstep)])
        if K:
            w.write(T.PLANT_FAULT, false_msg, int(stamps[0]))
            w.write(T.FAULT_DETECTED, false_msg, int(stamps[0]))
        done = 0
        for position, topic, ns in sorted(events) + [(K * len(_STEP), None, None)]:
            for k0, k1, s0, s1 in _step_pieces(done, position, len(_STEP), _BLOCK_STEPS):
                w.write_steps(_STEP[s0:s1], [r[k0:k1, :] for r in rows[s0:s1]], stamps[k0:k1])
                if s1 == len(_STEP):
                    step_done()
            done = position
            if topic is not None:
                w.write(topic, true_msg, ns)
        if fault_ns is not None and (not K or fault_ns > stamps[-1]):
            w.write(T.PLANT_FAULT, true_msg, fault_ns)   # after the last step: kept, so that the run reads back the same
    return w.mcap_path


# ---------------------------------------------------------------------------------------------
# Summary and comparison


def _at_detection(values: np.ndarray, flag: np.ndarray, fallback: float) -> float:
    if values.size == 0:
        return fallback
    return float(values[int(np.argmax(flag))] if flag.any() else values[-1])


def summary(run: RunData, *, diverged: bool | None = None, diverged_at: float | None = None,
            divergence: str | None = None, wall_s: float = 0.0) -> dict:
    """The run's summary, with the same keys and definitions as ``SimResult.summary`` (both call
    :func:`ftc_core.scheme.simulation.summarize`). The thresholds are P_th (P_raw_th) at the detection
    step, or at the last step without a detection (they may be changed at run time); arm_time as
    in ``run.arm_time`` (None if never armed). The divergence arguments default to the run's
    (a bag does not record divergence); ``steps`` counts commands applied, one less than the
    samples when the run diverged (the simulator keeps the diverging sample)."""
    diverged = run.diverged if diverged is None else diverged
    diverged_at = run.diverged_at if diverged_at is None and diverged else diverged_at
    divergence = (run.divergence if divergence is None else divergence) if diverged else (divergence or "")
    p = run.params["diagnoser"] if run.params is not None else {}
    armed = run.t >= run.arm_time
    out = summarize(
        dt=run.dt, steps=max(run.steps - (1 if diverged else 0), 0), arm_time=run.arm_time,
        fault_time=run.fault_time, detection_time=run.detection_time,
        threshold=_at_detection(run.P_th, run.flag, p.get("threshold", math.nan)),
        raw_detection_time=run.raw_detection_time,
        raw_threshold=_at_detection(run.P_raw_th, run.raw_flag, p.get("raw_threshold", math.nan)),
        sup_P_after_arm=float(np.max(run.P[armed])) if armed.any() else -math.inf,
        t=run.t, x1=run.x[:, 0], u=run.u,
        diverged=diverged, diverged_at=diverged_at, divergence=divergence, wall_s=wall_s)
    for key in ("arm_time", "dt"):
        if out[key] is not None and not math.isfinite(out[key]):
            out[key] = None
    return out


def _max_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0:
        return 0.0
    d = np.abs(np.asarray(a, float) - np.asarray(b, float))
    both_nan = np.isnan(a) & np.isnan(b)
    d[both_nan] = 0.0
    d[np.isnan(d)] = math.inf
    return float(d.max())


def compare(a: RunData, b: RunData) -> dict:
    """How far two recordings of a run are apart (node graph vs ftc-sim), on their common stamps.

    Returns ``x``, ``xhat``, ``u``, ``P`` (max abs differences; NaN in both counts as equal, NaN in
    one as inf), ``max`` (the largest of them), ``steps_a``/``steps_b``/``common_steps``,
    ``detection_stamp_a``/``_b`` (ns, None without a detection) and ``detection_agrees``, the same
    for the comparison detector (``raw_...``), and ``same_steps`` (both hold the same stamps).
    """
    common, ia, ib = np.intersect1d(a.stamp_ns, b.stamp_ns, assume_unique=True, return_indices=True)
    out: dict[str, Any] = {"steps_a": a.steps, "steps_b": b.steps, "common_steps": int(common.size),
                           "same_steps": bool(a.steps == b.steps == common.size)}
    for name in ("x", "xhat", "u", "P"):
        out[name] = _max_abs_diff(getattr(a, name)[ia], getattr(b, name)[ib])
    out["max"] = max(out[name] for name in ("x", "xhat", "u", "P"))
    for prefix, attr in (("", "flag"), ("raw_", "raw_flag")):
        stamps = []
        for run in (a, b):
            f = getattr(run, attr)
            stamps.append(int(run.stamp_ns[int(np.argmax(f))]) if f.any() else None)
        out[f"{prefix}detection_stamp_a"], out[f"{prefix}detection_stamp_b"] = stamps
        out[f"{prefix}detection_agrees"] = stamps[0] == stamps[1]
    return out
