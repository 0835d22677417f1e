"""shoal from Python: cooperative AUV formation learning control, simulated.

The system of *adaptive formation learning control of AUVs* (two layers: a cooperative
estimator of the virtual leader over the graph, and a decentralized deterministic-learning
controller with a Gaussian RBF network per vehicle), run by shoal's Rust library: the same
entry point and the same bits as the ``supervisor`` command line.

- :func:`run` runs a run on any backend and returns a :class:`Result` whose arrays are
  numpy views of the run's in-memory telemetry (no copy);
- :func:`load` reads a run directory written by the CLI (or by ``run(out=...)``) into the
  same :class:`Result`;
- :func:`sweep` runs a sweep file and returns sweep.csv's rows, here or through any
  ``concurrent.futures.Executor`` (Dask, Ray, mpi4py, a process pool): :func:`run_point`
  runs one :class:`SweepPoint`;
- :class:`Sim` steps an in-process run, with vehicles the caller drives (``external``);
- :mod:`shoal.env` has :class:`~shoal.env.FormationEnv`, a PettingZoo ``ParallelEnv``.

Errors: bad input raises :class:`InputError` (a ``ValueError``) naming the file, key and
value; a divergence raises :class:`Diverged` (agent, time, quantity, and the result so far);
a run that fails otherwise raises :class:`RunFailed`; Ctrl-C stops a run at its next step
and raises ``KeyboardInterrupt`` (no process or shared memory left behind). Runs release
the GIL.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from . import _shoal
from ._shoal import Diverged, InputError, RunFailed

__all__ = [
    "Diverged",
    "InputError",
    "MissingQuantity",
    "Policy",
    "Result",
    "RunFailed",
    "Sim",
    "State",
    "SweepPoint",
    "VecSim",
    "load",
    "run",
    "run_point",
    "sweep",
]

PathLike = Union[str, "os.PathLike[str]"]

#: The quantities a :class:`Result` has as attributes, each (K, N, width) (width 1: (K, N)):
#: ``eta``, ``nu``, ``chi_hat``, ``tau``, ``tracking_error``, … (the library's list).
QUANTITIES = tuple(_shoal.GROUPS)


class MissingQuantity(KeyError, AttributeError):
    """A quantity or column this result does not have (a ``KeyError``, and an
    ``AttributeError`` so that ``hasattr(result, "measured")`` is simply False)."""


def _path(p: Optional[PathLike]) -> Optional[str]:
    return None if p is None else os.fspath(p)


class Result:
    """A run's outputs: its summary, its telemetry as numpy arrays, W̄ per agent.

    ``telemetry`` is one array (K, N, C): K telemetry rows (every
    ``output.telemetry_interval_s``, as telemetry.csv), N agents in id order, C columns
    (``columns``: telemetry.csv's after ``t_s`` and ``agent``, with the rest of the observer's
    estimate beside its first three and ``a_hat_error`` = ‖Âᵢ − A₀‖_F). Every quantity is a
    view into it, not a copy: ``eta``, ``nu``, ``tau``, ``eta_ref``, ``leader_eta``,
    ``alpha``, ``nn``, ``f``, ``w_abs_sum`` (K, N, 3); ``chi_hat`` (K, N, 6);
    ``tracking_error``, ``age``, ``a_hat_error`` (K, N); ``measured`` (K, N, 6) with sensor
    noise and ``tau_applied`` (K, N, 3) with thrust limits, where the run has them. Any
    column by name: ``result["u_m_s"]`` (K, N). A row where an agent had none (a restart at
    the very end) is NaN.

    Attributes:
        summary: summary.json as a dict (``final_state_sha256``, per-agent metrics, …);
            ``None`` for a run that did not complete.
        t: (K,) simulated times, s.
        steps: (K,) step indices k.
        weights: (N, 3, neurons) W̄ per agent (the learned one, or the one a recall run or
            a restarted agent ran on); empty (0, 3, 0) when the run has none.
        files: the figure files and report.md drawn (``run(figures=True)``).
        absent: columns with no values (a run directory's telemetry.csv does not hold the
            rest of χ̂ or ‖Â − A₀‖); a quantity made of them raises ``KeyError``.
    """

    def __init__(self, native: Mapping[str, Any]) -> None:
        self.telemetry = native["telemetry"]
        self.t = native["t"]
        self.steps = native["steps"]
        self.columns: List[str] = list(native["columns"])
        self.absent: List[str] = list(native["absent"])
        self.weights = native["weights"]
        self.files: List[str] = list(native["files"])
        text = native["summary"]
        self.summary: Optional[Dict[str, Any]] = None if text is None else json.loads(text)
        self._groups: Dict[str, Tuple[int, int]] = dict(native["groups"])
        self._index = {c: i for i, c in enumerate(self.columns)}

    @property
    def agents(self) -> int:
        """N."""
        return int(self.telemetry.shape[1])

    def __getitem__(self, column: str) -> Any:
        """Column ``column`` (a name of ``columns``), (K, N), a view."""
        try:
            i = self._index[column]
        except KeyError:
            raise MissingQuantity(
                f"{column!r} is not a telemetry column (columns: {', '.join(self.columns)})"
            ) from None
        if column in self.absent:
            raise MissingQuantity(f"{column!r} is not in this result (read from telemetry.csv, which does not hold it)")
        return self.telemetry[:, :, i]

    def quantity(self, name: str) -> Any:
        """Quantity ``name`` (one of ``QUANTITIES``) as a view (K, N, width), (K, N) if width 1."""
        g = self._groups.get(name)
        if g is None:
            raise MissingQuantity(
                f"{name!r}: this run has no such quantity (it has: {', '.join(self._groups)})"
            )
        first, width = g
        missing = [c for c in self.columns[first : first + width] if c in self.absent]
        if missing:
            raise MissingQuantity(
                f"{name!r}: columns {', '.join(missing)} are not in this result "
                "(read from telemetry.csv, which does not hold them; shoal.run keeps them)"
            )
        if width == 1:
            return self.telemetry[:, :, first]
        return self.telemetry[:, :, first : first + width]

    def __getattr__(self, name: str) -> Any:
        if name in QUANTITIES:
            return self.quantity(name)
        raise AttributeError(name)

    def __dir__(self) -> Iterable[str]:
        return list(super().__dir__()) + [q for q in QUANTITIES if q in self._groups]

    def to_pandas(self) -> Any:
        """The telemetry as a pandas DataFrame, one row per (step, agent) as telemetry.csv
        (columns ``t_s``, ``agent``, then ``columns``). Needs pandas."""
        try:
            import pandas as pd
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("Result.to_pandas() needs pandas: pip install pandas") from e
        import numpy as np

        k, n, c = self.telemetry.shape
        frame = pd.DataFrame(self.telemetry.reshape(k * n, c), columns=self.columns)
        frame.insert(0, "agent", np.tile(np.arange(1, n + 1), k))
        frame.insert(0, "t_s", np.repeat(self.t, n))
        return frame

    def __repr__(self) -> str:
        sha = (self.summary or {}).get("final_state_sha256", "none")
        return f"<shoal.Result: {self.telemetry.shape[0]} rows x {self.agents} agents, final_state_sha256 {sha[:12]}…>"


def _kills(kill: Iterable[Union[str, Tuple[int, float]]]) -> List[Tuple[int, float]]:
    out = []
    for k in kill:
        if isinstance(k, str):
            agent, sep, t = k.partition("@")
            try:
                if not sep:
                    raise ValueError
                out.append((int(agent), float(t)))
            except ValueError:
                raise InputError(f"kill {k!r}: write AGENT@T_S, e.g. 3@150") from None
        else:
            agent, t = k
            out.append((int(agent), float(t)))
    return out


def _iox_prefix(given: Optional[str]) -> Optional[str]:
    """The iceoryx2 prefix: the one given, else ``$SHOAL_IOX_PREFIX`` (as the CLI's)."""
    return given if given is not None else (os.environ.get("SHOAL_IOX_PREFIX") or None)


def _iox_root(given: Optional[PathLike]) -> Optional[str]:
    """The iceoryx2 root: the one given, else ``$SHOAL_IOX_ROOT`` (as the CLI's)."""
    return _path(given) if given is not None else (os.environ.get("SHOAL_IOX_ROOT") or None)


def _wrap_diverged(e: Diverged) -> Diverged:
    so_far = getattr(e, "result", None)
    if isinstance(so_far, dict):
        e.result = Result(so_far)
    return e


def run(
    topology: PathLike,
    *,
    scenario: Optional[PathLike] = None,
    duration_s: Optional[float] = None,
    seed: Optional[int] = None,
    set: Optional[Mapping[str, Any]] = None,
    controller: Optional[str] = None,
    mode: str = "learn",
    weights: Optional[PathLike] = None,
    kill: Iterable[Union[str, Tuple[int, float]]] = (),
    backend: str = "in-process",
    out: Optional[PathLike] = None,
    figures: bool = False,
    agent: int = 1,
    mcap: bool = True,
    agent_bin: Optional[PathLike] = None,
    iox_prefix: Optional[str] = None,
    iox_root: Optional[PathLike] = None,
    step_timeout_s: float = 10.0,
    hosts: Optional[PathLike] = None,
    key_file: Optional[PathLike] = None,
    encrypt: bool = False,
    link_auth: bool = True,
) -> Result:
    """Runs one run and returns its :class:`Result` (the same bits as the CLI).

    Args:
        topology: a topology file (``topologies/ring.toml``) or a generated graph
            (``"ring:10"``, ``"random:20:0.2:7"``), as ``--topology``.
        scenario: a scenario file; default: the built-in paper scenario.
        duration_s: overrides the scenario's duration, s (``--duration-s``).
        seed: overrides the scenario's seed.
        set: key paths of the scenario and their values, as a sweep's ``[set]``:
            ``{"channel.loss": 0.3, "vehicles[2].mass_kg": 21.0}``.
        controller: layer 2's law, overriding the scenario's ``controller.kind``
            (``--controller``): ``"ddl"`` (the paper's), ``"pid"``, ``"smc"``, ``"adaptive"`` or ``"mpc"``.
        mode: ``"learn"`` or ``"recall"`` (recall needs ``weights``; ``ddl`` only).
        weights: the ``weights/`` directory of a learning run (recall; restarts).
        kill: planned restarts, ``"3@150"`` or ``(3, 150.0)`` (``--kill``; need ``weights``).
        backend: ``"in-process"`` (the reference), ``"multi-process"`` (one agent process per
            vehicle over iceoryx2, started as ``python -m shoal._agent`` unless
            ``agent_bin`` names the ``agent`` binary) or ``"multi-host"`` (``hosts=``; the
            package built with the ``hosts`` feature).
        out: also write the run directory as the CLI does (telemetry.csv, summary.json,
            weights/, run.mcap unless ``mcap=False``); default: nothing is written.
        figures: draw the paper's figures and report.md into ``out`` (for ``agent``).
        iox_prefix, iox_root: isolate a multi-process run's shared memory (default:
            ``$SHOAL_IOX_PREFIX`` and ``$SHOAL_IOX_ROOT``, as the CLI's, else iceoryx2's).
        step_timeout_s: a multi-process or multi-host step that takes longer stops the run.
        hosts, key_file: the multi-host backend's hosts file and key (``--hosts``, ``--key-file``):
            with a key, every message of the run is sealed under it (README "Who can read,
            stop or steer a run").
        encrypt: with ``key_file``, also encrypt every message of the run (``--encrypt``).
        link_auth: with ``key_file``, zenoh's link authentication (``False``:
            ``--no-link-auth``, for daemons started with it).

    Raises:
        InputError: bad input (nothing was run or written), the message naming it.
        Diverged: a vehicle diverged; ``.result`` holds the run so far (in-process).
        RunFailed: the run could not complete (an agent process died, a timeout, …).
        KeyboardInterrupt: Ctrl-C, within one step.
    """
    try:
        native = _shoal.run(
            os.fspath(topology),
            scenario=_path(scenario),
            duration_s=duration_s,
            seed=seed,
            set=dict(set) if set is not None else None,
            controller=controller,
            mode=mode,
            weights=_path(weights),
            kill=_kills(kill),
            backend=backend,
            out=_path(out),
            figures=figures,
            agent=agent,
            mcap=mcap,
            agent_bin=_path(agent_bin),
            iox_prefix=_iox_prefix(iox_prefix),
            iox_root=_iox_root(iox_root),
            step_timeout_s=step_timeout_s,
            hosts=_path(hosts),
            key_file=_path(key_file),
            encrypt=encrypt,
            link_auth=link_auth,
        )
    except Diverged as e:
        raise _wrap_diverged(e)
    return Result(native)


def load(run_dir: PathLike) -> Result:
    """The :class:`Result` of a run directory (``supervisor``'s ``OUT``, or ``run(out=...)``):
    telemetry.csv's values to the bit, summary.json, and W̄ from ``weights/`` (learning
    runs). telemetry.csv does not hold the last three components of χ̂ nor ‖Â − A₀‖: they
    are listed in ``Result.absent`` and ``chi_hat``/``a_hat_error`` raise ``KeyError``.

    Raises:
        InputError: not a run directory, or a file in it that cannot be read.
    """
    return Result(_shoal.load(os.fspath(run_dir)))


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep, for an executor: picklable, holding only paths and options, so
    that any worker that sees the same files (a shared filesystem: the sweep file, its
    scenario and topology files, W̄ for a recall sweep, and ``out``) runs it with
    :func:`run_point`.

    Attributes:
        file: the sweep file (absolute).
        out: the sweep's output directory (absolute), prepared by :func:`sweep`.
        index: the run's index (sweep.csv's ``index``).
        backend, agent_bin, iox_prefix, iox_root, step_timeout_s: as for :func:`sweep`.
    """

    file: str
    out: str
    index: int
    backend: str = "in-process"
    agent_bin: Optional[str] = None
    iox_prefix: Optional[str] = None
    iox_root: Optional[str] = None
    step_timeout_s: float = 10.0


def run_point(point: SweepPoint) -> Dict[str, Any]:
    """Runs one run of a sweep into ``point.out/runs/<index>/`` (written beside it and renamed
    when complete; a run whose result is there already is not run again) and returns its
    result: result.json's fields (``index``, ``params``, ``seed``, ``status``, ``reason``,
    ``wall_s``, ``kpi``). A run that diverges or fails is a result, not an exception.

    Raises:
        InputError: ``point.out`` holds another sweep, or the run cannot be planned here.
        RunFailed: its directory cannot be written.
    """
    text = _shoal.sweep_point(
        point.file,
        point.out,
        point.index,
        backend=point.backend,
        agent_bin=point.agent_bin,
        iox_prefix=point.iox_prefix,
        iox_root=point.iox_root,
        step_timeout_s=point.step_timeout_s,
    )
    return json.loads(text)


def sweep(
    file: PathLike,
    *,
    out: Optional[PathLike] = None,
    jobs: Optional[int] = None,
    resume: bool = False,
    fresh: bool = False,
    backend: str = "in-process",
    agent_bin: Optional[PathLike] = None,
    iox_prefix: Optional[str] = None,
    iox_root: Optional[PathLike] = None,
    step_timeout_s: float = 10.0,
    as_frame: Optional[bool] = None,
    executor: Any = None,
) -> Any:
    """Runs the sweep ``file`` as ``supervisor sweep`` does (into ``out``, default
    ``runs/sweep-<name>``, with sweep.csv, figures and report.md) and returns sweep.csv's
    rows: a pandas DataFrame if pandas is installed (or ``as_frame=True``), else a list of
    dicts of str (``as_frame=False``).

    Args:
        jobs: runs at once (default: one per core; not with ``executor``).
        resume: skip the runs whose result is complete in ``out``.
        fresh: replace a different sweep already in ``out``.
        backend: ``"in-process"`` or ``"multi-process"`` (each run's agents as processes).
        executor: a ``concurrent.futures.Executor`` (``ProcessPoolExecutor(4)``,
            ``dask.distributed.Client().get_executor()``, ``mpi4py.futures.MPIPoolExecutor()``)
            or anything with its ``map(fn, iterable)`` (Ray's ``ray.util.multiprocessing.Pool``):
            every run is checked and planned here, ``out`` prepared, then each run
            that is not complete is one call of :func:`run_point` on a :class:`SweepPoint`
            through ``executor.map``; the table, figures and report are written here from
            the results (``supervisor sweep --collect``). Workers on other machines need the
            files of :class:`SweepPoint` at the same paths.

    Raises:
        InputError: a bad sweep file (every problem named), or ``out`` holding another sweep.
        RunFailed: a run failed for a reason other than its own divergence (diverged runs
            are rows with status ``diverged``), or, with ``executor``, runs without a result
            (named) once the executor is done.
        KeyboardInterrupt: Ctrl-C (the finished runs are kept; ``resume=True`` goes on).
    """
    if executor is None:
        dir_ = _shoal.sweep(
            os.fspath(file),
            out=_path(out),
            jobs=jobs,
            resume=resume,
            fresh=fresh,
            backend=backend,
            agent_bin=_path(agent_bin),
            iox_prefix=_iox_prefix(iox_prefix),
            iox_root=_iox_root(iox_root),
            step_timeout_s=step_timeout_s,
        )
    else:
        if jobs is not None:
            raise InputError(
                "jobs= is for a sweep without an executor: the executor decides how many run at once"
            )
        if not callable(getattr(executor, "map", None)):
            raise InputError(
                "executor must be a concurrent.futures.Executor or have its map(fn, iterable)"
                f" (got {type(executor).__name__}, which has no map)"
            )
        file_ = os.path.abspath(os.fspath(file))
        dir_, todo = _shoal.sweep_pending(file_, out=_path(out), resume=resume, fresh=fresh)
        dir_ = os.path.abspath(dir_)
        points = [
            SweepPoint(
                file=file_,
                out=dir_,
                index=i,
                backend=backend,
                agent_bin=_path(agent_bin),
                iox_prefix=_iox_prefix(iox_prefix),
                iox_root=_iox_root(iox_root),
                step_timeout_s=step_timeout_s,
            )
            for i in todo
        ]
        for _ in executor.map(run_point, points):
            pass
        _shoal.sweep_collect(file_, dir_)
    path = os.path.join(dir_, "sweep.csv")
    if as_frame is not False:
        try:
            import pandas as pd

            return pd.read_csv(path)
        except ImportError:
            if as_frame:
                raise ImportError("sweep(as_frame=True) needs pandas: pip install pandas") from None
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


class State:
    """Every agent at the current time t_k of a :class:`Sim` (arrays by agent, id order).

    Attributes:
        step: k, the next step to take.
        t: t_k, s.
        eta, nu: (N, 3) η(t_k), ν(t_k).
        eta_sensed, nu_sensed: (N, 3) η(t_k), ν(t_k) as the vehicle's sensors give them (what
            its layer 2 sees: with the noise of the step from t_k; η and ν in a world
            without sensor noise).
        chi_hat: (N, 6) each agent's estimate of the leader's state.
        a_hat: (N, 6, 6) each agent's estimate of A₀.
        eta_ref: (N, 3) η̂ᵢ + dᵢ*, the reference its layer 1 gives it.
        reference: (N, 3) η₀ + dᵢ*, its true reference.
        tau: (N, 3) the τ commanded over the last step (zeros before the first).
        tracking_error: (N,) ‖(x, y) − the true reference's (x, y)‖, m.
        leader: (6,) the leader's χ₀(t_k).
    """

    __slots__ = (
        "step",
        "t",
        "eta",
        "nu",
        "eta_sensed",
        "nu_sensed",
        "chi_hat",
        "a_hat",
        "eta_ref",
        "reference",
        "tau",
        "tracking_error",
        "leader",
    )

    def __init__(self, native: Mapping[str, Any]) -> None:
        for k in self.__slots__:
            setattr(self, k, native[k])

    def __getitem__(self, name: str) -> Any:
        return getattr(self, name)

    def __repr__(self) -> str:
        return f"<shoal.State k={self.step} t={self.t} s, {len(self.tracking_error)} agents>"


class Sim:
    """An in-process run stepped by its caller.

    ``Sim(topology, ...)`` takes the inputs of :func:`run` (scenario, duration_s, seed, set,
    controller, mode, weights). Stepped to its end it gives :func:`run`'s result bit for bit
    (:meth:`finish`).

    ``external`` lists vehicles the caller drives: each :meth:`step` takes their τ (N, N, N·m
    in the body frame), held over the step and applied through the thrusters' limits,
    instead of their controller's; their observer (layer 1) still runs and their estimates
    still reach their neighbours. Their network neither acts nor learns. With
    ``residual=True`` the τ given is added to the controller's instead (its learning goes on).

    Example::

        sim = shoal.Sim("ring:5", duration_s=120, external=[2])
        while sim.steps_left:
            s = sim.state()
            sim.step(tau={2: my_law(s.eta[1], s.nu[1], s.eta_ref[1])})
        result = sim.finish()
    """

    def __init__(
        self,
        topology: PathLike,
        *,
        scenario: Optional[PathLike] = None,
        duration_s: Optional[float] = None,
        seed: Optional[int] = None,
        set: Optional[Mapping[str, Any]] = None,
        controller: Optional[str] = None,
        mode: str = "learn",
        weights: Optional[PathLike] = None,
        external: Sequence[int] = (),
        residual: bool = False,
    ) -> None:
        self._native = _shoal.NativeSim(
            os.fspath(topology),
            scenario=_path(scenario),
            duration_s=duration_s,
            seed=seed,
            set=dict(set) if set is not None else None,
            controller=controller,
            mode=mode,
            weights=_path(weights),
            external=[int(i) for i in external],
            residual=residual,
        )

    def step(self, n: int = 1, tau: Optional[Mapping[int, Any]] = None) -> "Sim":
        """Takes ``n`` communication steps (default 1). ``tau`` maps every external vehicle
        to its τ (three numbers), held over the ``n`` steps.

        Raises:
            InputError: fewer than ``n`` steps left, or ``tau`` not naming exactly the
                external vehicles, or a τ that is not three finite numbers (nothing done).
            Diverged: a vehicle diverged (the run has ended; ``.result`` holds it so far).
            KeyboardInterrupt: Ctrl-C, between two steps (the run is intact).
        """
        if n < 0:
            raise InputError(f"step({n}): the number of steps must be >= 0")
        pairs: List[Tuple[int, Tuple[float, float, float]]] = []
        for vid, t in (tau or {}).items():
            vals = [float(x) for x in (t.tolist() if hasattr(t, "tolist") else t)]
            if len(vals) != 3:
                raise InputError(
                    f"tau for vehicle {vid}: give three numbers (tau_u N, tau_v N, tau_r N m), got {len(vals)}"
                )
            pairs.append((int(vid), (vals[0], vals[1], vals[2])))
        try:
            self._native.step(int(n), pairs)
        except Diverged as e:
            raise _wrap_diverged(e)
        return self

    def state(self) -> State:
        """The :class:`State` at the current time (before the next step)."""
        return State(self._native.state())

    def kill(self, agent: int) -> None:
        """Restarts ``agent`` at the next step boundary as ``--kill`` does: it reloads its W̄
        from ``weights`` (so the Sim needs ``weights=``) and rejoins from its neighbours'
        estimates; an external vehicle stays external."""
        self._native.kill(int(agent))

    def finish(self) -> Result:
        """After the last step: the run's :class:`Result` (as :func:`run` returns it)."""
        return Result(self._native.finish())

    @property
    def steps_left(self) -> int:
        """Steps left to take."""
        return int(self._native.steps_left)

    @property
    def next_step(self) -> int:
        """The next step k."""
        return int(self._native.next_step)

    @property
    def t(self) -> float:
        """The current time t_k, s."""
        return self._native.next_step * self._native.dt_s

    @property
    def dt_s(self) -> float:
        """The communication step h, s."""
        return float(self._native.dt_s)

    @property
    def duration_s(self) -> float:
        """The run's duration, s."""
        return float(self._native.duration_s)

    @property
    def agents(self) -> int:
        """N."""
        return int(self._native.agents)

    @property
    def external(self) -> List[int]:
        """The vehicles the caller drives."""
        return list(self._native.external)

    def tau_limits(self) -> List[Optional[Tuple[float, float, float]]]:
        """Each vehicle's thrust limits (τ_u, τ_v, τ_r), or None where it has none."""
        return [None if l is None else tuple(l) for l in self._native.tau_limits()]

    def __repr__(self) -> str:
        return f"<shoal.Sim {self.agents} agents, k={self.next_step}, {self.steps_left} steps left>"


class VecSim:
    """B in-process runs of one topology and scenario stepped together across the machine's
    cores (the library's ``run::batch::Batch``): the first step towards thousands of fleets
    per call (issue 36).

    ``VecSim(num_envs, topology, ...)`` takes :class:`Sim`'s inputs and ``threads`` (default:
    every core). Environment b's episode e runs with seed ``seed + b + e * num_envs``
    (``seed`` defaults to the scenario's), so each is the run a :class:`Sim` with that seed
    gives, bit for bit. :attr:`state` holds numpy arrays of shape (B, N, ·) (``eta``,
    ``nu``, ``eta_sensed``, ``nu_sensed`` (as :class:`State`'s), ``chi_hat``, ``a_hat`` (B, N, 6, 6), ``eta_ref``, ``reference``, ``tau``,
    ``tracking_error`` (B, N), ``leader`` (B, 6)) that share the batch's memory: no copy,
    updated in place by every :meth:`step`, valid as long as the VecSim (read them, or copy
    what you keep).

    An environment that takes its last step or diverges is reported by :meth:`ended`
    (``"truncated"``, ``"diverged"`` with why); at the next :meth:`step` it is reset to its
    next episode instead of stepped (its τ ignored, ``"reset"``), as Gymnasium 1.x's
    next-step autoreset does. Bad input (``num_envs`` not an int of at least 1, a seed
    outside 0..2**64 - 1, a τ of another shape or with a value that is not finite) raises
    :class:`InputError` naming it.

    ``randomize`` draws scenario keys per environment from its seed (the library's
    ``config::randomize``): ``{"vehicles[*].mass_kg": ("uniform", 0.8, 1.2, "scale"),
    "environment.current_m_s[0]": ("normal", 0.2, 0.05, "set")}``, a distribution
    (``"uniform"`` a ≤ b, ``"normal"`` mean a and deviation b, ``"loguniform"`` 0 < a ≤ b) and
    how the number enters (``"set"``, ``"scale"`` the key's value, ``"add"`` to it); a
    ``[*]`` draws once per element. :meth:`drawn` says what an environment got.
    """

    def __init__(
        self,
        num_envs: int,
        topology: PathLike,
        *,
        scenario: Optional[PathLike] = None,
        duration_s: Optional[float] = None,
        seed: Optional[int] = None,
        set: Optional[Mapping[str, Any]] = None,
        controller: Optional[str] = None,
        mode: str = "learn",
        weights: Optional[PathLike] = None,
        external: Sequence[int] = (),
        residual: bool = False,
        threads: Optional[int] = None,
        randomize: Optional[Mapping[str, Tuple[str, float, float, str]]] = None,
    ) -> None:
        self._native = _shoal.NativeVecSim(
            num_envs,
            os.fspath(topology),
            scenario=_path(scenario),
            duration_s=duration_s,
            seed=seed,
            set=dict(set) if set is not None else None,
            controller=controller,
            mode=mode,
            weights=_path(weights),
            external=[int(i) for i in external],
            residual=residual,
            threads=threads,
            randomize=dict(randomize) if randomize is not None else None,
        )
        #: The (B, N, ·) arrays, shared with the batch (class docs).
        self.state: Dict[str, Any] = self._native.views()
        for a in self.state.values():
            a.flags.writeable = False

    def step(self, tau: Any) -> None:
        """One step of every environment; ``tau`` is (B, E, 3), the external vehicles' τ in
        the order of :attr:`external` (E = 0: an empty (B, 0, 3) array)."""
        import numpy as np

        self._native.step(np.asarray(tau, dtype=np.float64))

    def drawn(self, env: int) -> Tuple[int, List[Tuple[str, float]]]:
        """Environment ``env``'s seed in its current episode and the values its randomised
        keys were drawn (``Sim(seed=seed, set=dict(values))`` is the same run)."""
        return self._native.drawn(env)

    def ended(self) -> List[Tuple[str, str]]:
        """Per environment, what the last step did: ``("no", "")``, ``("truncated", "")``,
        ``("diverged", why)`` or ``("reset", "")``."""
        return self._native.ended()

    @property
    def steps(self) -> List[int]:
        """Each environment's next step k."""
        return self._native.steps()[0]

    @property
    def episodes(self) -> List[int]:
        """Each environment's episode."""
        return self._native.steps()[1]

    @property
    def num_envs(self) -> int:
        """B."""
        return self._native.num_envs

    @property
    def agents(self) -> int:
        """N, the agents of each environment."""
        return self._native.agents

    @property
    def external(self) -> List[int]:
        """The external vehicles, ascending."""
        return self._native.external

    @property
    def threads(self) -> int:
        """The threads it steps on."""
        return self._native.threads

    @property
    def dt_s(self) -> float:
        """The communication step h, s."""
        return self._native.dt_s


class Policy:
    """A trained policy's network, the one ``controller.kind = "policy"`` runs (the library's
    ``model::controller::policy``; docs/learning.md): an MLP shared by every vehicle from six
    features of its observation (η, ν and η̂ᵢ + dᵢ*: the position error to the reference in
    the body frame, the heading error, ν; each divided by ``input_scale``) through tanh
    hidden layers to ``action_scale * tanh(...)``, τ in N, N, N·m. ``residual=True``: its τ
    adds to the DDL law's, whose network goes on learning.

    :meth:`act` evaluates it natively on a batch, with its own parameters or a parameter
    vector per environment (a population in training), and gives the bits a run with the
    policy file gives. :meth:`save` writes the policy file (JSON, with what trained it) that
    a scenario names as ``controller.policy.file``; :meth:`load` reads one.
    """

    def __init__(
        self,
        hidden: Sequence[int] = (16,),
        *,
        input_scale: Sequence[float] = (10.0, 10.0, 1.0, 2.0, 2.0, 0.5),
        action_scale: Sequence[float] = (150.0, 100.0, 40.0),
        residual: bool = False,
        params: Optional[Sequence[float]] = None,
        _native: Any = None,
        _training: Optional[Dict[str, Any]] = None,
    ) -> None:
        if _native is None:
            _native = _shoal.NativePolicy(
                [int(h) for h in hidden],
                [float(v) for v in input_scale],
                [float(v) for v in action_scale],
                bool(residual),
                None if params is None else [float(v) for v in np.asarray(params, dtype=np.float64).ravel()],
            )
        self._native = _native
        self.training: Dict[str, Any] = dict(_training or {})

    @classmethod
    def load(cls, path: PathLike) -> "Policy":
        """The policy file ``path`` (``training`` holds what trained it)."""
        native, training = _shoal.NativePolicy.load(os.fspath(path))
        return cls(_native=native, _training=json.loads(training))

    def save(self, path: PathLike, training: Optional[Mapping[str, Any]] = None) -> None:
        """Writes the policy file ``path`` (atomically), with ``training`` (default: this
        policy's) as what trained it."""
        t = dict(self.training if training is None else training)
        self._native.save(os.fspath(path), json.dumps(t))

    def with_params(self, params: Sequence[float]) -> "Policy":
        """The same network with ``params``."""
        return Policy(
            _native=self._native.with_params([float(v) for v in np.asarray(params, dtype=np.float64).ravel()]),
            _training=self.training,
        )

    def act(self, obs: Any, params: Any = None) -> np.ndarray:
        """τ (…, 3) for observations (…, 9); ``params`` (P,) replaces the policy's own, and
        (B, P) gives each of the B leading rows of ``obs`` (B, …, 9) its own."""
        o = np.ascontiguousarray(obs, dtype=np.float64)
        p = None if params is None else np.ascontiguousarray(params, dtype=np.float64)
        return self._native.act(o, p)

    @property
    def num_params(self) -> int:
        """P, how many parameters it has."""
        return self._native.num_params

    @property
    def params(self) -> np.ndarray:
        """Its parameters (a copy)."""
        return self._native.params

    @property
    def hidden(self) -> List[int]:
        return self._native.hidden

    @property
    def input_scale(self) -> List[float]:
        return self._native.input_scale

    @property
    def action_scale(self) -> List[float]:
        return self._native.action_scale

    @property
    def residual(self) -> bool:
        return self._native.residual

    def __repr__(self) -> str:
        kind = "residual" if self.residual else "replacing"
        return f"<shoal.Policy hidden={self.hidden}, {self.num_params} parameters, {kind}>"
