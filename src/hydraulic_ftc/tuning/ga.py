"""Genetic optimisation (pymoo GA) of a tuning problem with parallel evaluation.

* The GA is pymoo's single-objective ``GA`` (tournament selection, SBX crossover,
  polynomial mutation, (mu + lambda) elitist survival), seeded: its random generator lives
  in the algorithm object, so a pickled algorithm resumes the very same search.
* Populations are evaluated by an :class:`Evaluator` backend: :class:`SerialEvaluator`,
  :class:`LocalEvaluator` (a pool of warmed worker processes: each loads the compiled
  kernel from numba's on-disk cache once, then runs many evaluations) or
  :class:`DaskEvaluator` (a ``dask.distributed`` cluster; the workers need this package
  installed). Evaluations return metrics only (``problem.evaluate``), in input order, so
  every backend gives the same costs and the same search.
* The state is checkpointed after every generation (``checkpoint.pkl``, written
  atomically); :func:`run_ga` with ``resume=`` continues it.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hydraulic_ftc.errors import ConfigError

CHECKPOINT_VERSION = 1


# ------------------------------------------------------------------------------------------
# evaluation backends
# ------------------------------------------------------------------------------------------


def evaluate_task(task) -> dict:
    """Worker entry point: ``(problem, x_or_settings) -> metrics``."""
    problem, payload = task
    return problem.evaluate(payload)


def _warm(_=None) -> bool:
    from hydraulic_ftc.tuning.problems import warm_kernel

    warm_kernel()
    return True


class SerialEvaluator:
    """Evaluate in this process."""

    n_workers = 1
    name = "serial"

    def map(self, tasks: list) -> list[dict]:
        return [evaluate_task(t) for t in tasks]

    def warm(self) -> None:
        _warm()

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _worker_init() -> None:
    from hydraulic_ftc.interrupts import worker_signals

    worker_signals()  # the parent handles SIGINT; SIGTERM ends the worker
    _warm()


class LocalEvaluator(SerialEvaluator):
    """A pool of local worker processes, each warmed (kernel loaded) when it starts.

    Leaving its ``with`` block by an exception (an interrupt) terminates the workers at
    once instead of waiting for their running evaluations.
    """

    name = "local"

    def __init__(self, workers: int | None = None):
        n = workers or os.cpu_count() or 1
        if n < 1:
            raise ConfigError(f"workers must be >= 1, got {workers}")
        self.n_workers = n
        self._pool = ProcessPoolExecutor(max_workers=n, initializer=_worker_init)

    def __exit__(self, exc_type, *exc):
        if exc_type is not None:
            from hydraulic_ftc.interrupts import terminate_pool

            terminate_pool(self._pool)
        else:
            self.close()

    def map(self, tasks: list) -> list[dict]:
        return list(self._pool.map(evaluate_task, tasks))

    def warm(self) -> None:
        # one trivial task per worker makes every worker start (and run its initializer)
        list(self._pool.map(_noop, range(self.n_workers)))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _noop(i):
    return i


class DaskEvaluator(SerialEvaluator):
    """Evaluate on a ``dask.distributed`` cluster (scheduler address or a Client)."""

    name = "dask"

    def __init__(self, scheduler: Any, timeout_s: float = 10.0):
        try:
            from distributed import Client
        except ImportError as e:  # pragma: no cover - a pinned dependency
            raise ConfigError(f"dask.distributed is not installed: {e}") from None
        self._own = not isinstance(scheduler, Client)
        if self._own:
            addr = str(scheduler)
            try:
                self.client = Client(addr, timeout=f"{timeout_s}s", set_as_default=False)
            except (OSError, TimeoutError, ValueError) as e:
                raise ConfigError(f"cannot reach the Dask scheduler at {addr!r}: {e}") from None
        else:
            self.client = scheduler
        self.address = self.client.scheduler.address

    @property
    def n_workers(self) -> int:  # type: ignore[override]
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    def warm(self) -> None:
        self.client.run(_warm)

    def map(self, tasks: list) -> list[dict]:
        futs = self.client.map(evaluate_task, tasks, pure=False)
        return self.client.gather(futs)

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_evaluator(workers: int | None = None, scheduler: Any = None):
    """Dask if ``scheduler`` is given, serial for ``workers == 1``, else local processes."""
    if scheduler:
        return DaskEvaluator(scheduler)
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        return SerialEvaluator()
    return LocalEvaluator(workers)


def evaluate_many(problem, payloads, evaluator=None) -> list[dict]:
    """Evaluate decision vectors (or settings objects) of ``problem`` with a backend."""
    ev = evaluator or SerialEvaluator()
    return ev.map([(problem, p) for p in payloads])


# ------------------------------------------------------------------------------------------
# the GA
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GaOptions:
    """GA settings. ``population`` None: Matlab's default for the problem's size (the
    thesis used Matlab's standard GA settings, D.2); ``generations`` counts the initial
    population as generation 1 (pymoo's ``n_gen``)."""

    generations: int = 10
    population: int | None = None
    seed: int = 0
    crossover_prob: float = 0.9
    crossover_eta: float = 15.0
    mutation_eta: float = 20.0

    def validate(self) -> None:
        if not isinstance(self.generations, int) or self.generations < 1:
            raise ConfigError(f"generations must be an integer >= 1, got {self.generations}")
        if self.population is not None and self.population < 2:
            raise ConfigError(f"population must be >= 2, got {self.population}")


@dataclass
class GaResult:
    problem: Any
    options: GaOptions
    history: list[dict]
    best_x: np.ndarray
    best_cost: float
    best_metrics: dict
    population_x: np.ndarray
    population_f: np.ndarray
    evaluations: int
    wall_s: float
    evaluator: str
    n_workers: int
    checkpoint: Path | None = None
    extra: dict = field(default_factory=dict)

    def best_settings(self):
        return self.problem.settings_from(self.best_x)


def _bounds_problem(problem):
    from pymoo.core.problem import Problem

    vs = problem.variables()
    return Problem(n_var=len(vs), n_obj=1, xl=np.array([v.low for v in vs]),
                   xu=np.array([v.high for v in vs]))


def _algorithm(problem, opt: GaOptions):
    from pymoo.algorithms.soo.nonconvex.ga import GA
    from pymoo.operators.crossover.sbx import SBX
    from pymoo.operators.mutation.pm import PM
    from pymoo.operators.sampling.rnd import FloatRandomSampling

    from hydraulic_ftc.tuning.problems import matlab_population

    pop = opt.population or matlab_population(len(problem.variables()))
    sampling = FloatRandomSampling()
    seeds = problem.initial_x() if hasattr(problem, "initial_x") else None
    if seeds is not None and len(seeds):
        # given starting points (e.g. shipped presets) plus seeded uniform random points
        vs = problem.variables()
        lo = np.array([v.low for v in vs])
        hi = np.array([v.high for v in vs])
        rng = np.random.default_rng(opt.seed)
        n_rand = max(pop - len(seeds), 0)
        sampling = np.vstack([np.asarray(seeds, dtype=float)[:pop],
                              lo + rng.random((n_rand, len(vs))) * (hi - lo)])
    alg = GA(pop_size=pop, sampling=sampling,
             crossover=SBX(prob=opt.crossover_prob, eta=opt.crossover_eta),
             mutation=PM(eta=opt.mutation_eta), eliminate_duplicates=True)
    # termination is handled here (generation counter in the checkpoint), not by pymoo
    alg.setup(_bounds_problem(problem), termination=("n_gen", 10**9), seed=opt.seed,
              verbose=False)
    return alg


CHECKPOINT_MAGIC = b"HFTC-GA-CHECKPOINT\n"


def checkpoint_key_path() -> Path:
    """The per-user secret that signs checkpoints (``HFTC_CHECKPOINT_KEY`` overrides)."""
    env = os.environ.get("HFTC_CHECKPOINT_KEY")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "hydraulic_ftc" / "checkpoint.key"


def _checkpoint_key(create: bool) -> bytes | None:
    import secrets

    kp = checkpoint_key_path()
    try:
        key = kp.read_bytes()
        if len(key) >= 32:
            return key
    except OSError:
        pass
    if not create:
        return None
    kp.parent.mkdir(parents=True, exist_ok=True)
    key = secrets.token_bytes(32)
    fd, tmp = tempfile.mkstemp(prefix=".key-", dir=kp.parent)
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(key)
        try:  # never replace a key another process created meanwhile
            os.link(tmp, kp)
        except FileExistsError:
            pass
    finally:
        Path(tmp).unlink(missing_ok=True)
    return kp.read_bytes()


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` atomically (temp file in the same folder, then rename).

    Format: the line ``HFTC-GA-CHECKPOINT``, one line of JSON header (format version,
    generations done, payload length, HMAC-SHA256 of the payload under the per-user key of
    :func:`checkpoint_key_path`), then the dill payload. :func:`load_checkpoint` checks the
    header and the HMAC *before* unpickling, so a checkpoint written by another user or
    machine, or altered, is refused instead of run.
    """
    import hashlib
    import hmac
    import json

    import dill

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = dill.dumps(state)
    key = _checkpoint_key(create=True)
    header = {"format": "hydraulic_ftc GA checkpoint", "version": CHECKPOINT_VERSION,
              "generations": len(state.get("history", [])), "payload_bytes": len(payload),
              "hmac_sha256": hmac.new(key, payload, hashlib.sha256).hexdigest()}
    fd, tmp = tempfile.mkstemp(prefix=".ckpt-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(CHECKPOINT_MAGIC)
            fh.write(json.dumps(header).encode() + b"\n")
            fh.write(payload)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_checkpoint_header(path: str | Path) -> tuple[dict, bytes]:
    """(header, payload) of a checkpoint, checked: format, version, length and HMAC.

    Nothing is unpickled here. Raises :class:`ConfigError` naming what is wrong.
    """
    import hashlib
    import hmac
    import json

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--resume {path}: checkpoint not found")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"--resume {path}: cannot read: {e.strerror}") from None
    if not data.startswith(CHECKPOINT_MAGIC):
        raise ConfigError(f"--resume {path}: not a hydraulic_ftc GA checkpoint (no "
                          "HFTC-GA-CHECKPOINT header); nothing was loaded")
    rest = data[len(CHECKPOINT_MAGIC):]
    line, _, payload = rest.partition(b"\n")
    try:
        header = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        raise ConfigError(f"--resume {path}: damaged checkpoint header") from None
    if not isinstance(header, dict) or header.get("version") != CHECKPOINT_VERSION:
        raise ConfigError(f"--resume {path}: checkpoint format version "
                          f"{header.get('version') if isinstance(header, dict) else '?'} "
                          f"is not {CHECKPOINT_VERSION}")
    if header.get("payload_bytes") != len(payload):
        raise ConfigError(f"--resume {path}: truncated or damaged checkpoint")
    key = _checkpoint_key(create=False)
    mac = hmac.new(key, payload, hashlib.sha256).hexdigest() if key else ""
    if not key or not hmac.compare_digest(mac, str(header.get("hmac_sha256", ""))):
        raise ConfigError(
            f"--resume {path}: the checkpoint's signature does not match this user's key "
            f"({checkpoint_key_path()}); it was written elsewhere or altered, and is not "
            "loaded (unpickling it could run arbitrary code)")
    return header, payload


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint written by :func:`save_checkpoint` (verified before unpickling)."""
    import dill

    _, payload = read_checkpoint_header(path)
    try:
        state = dill.loads(payload)
    except Exception as e:
        raise ConfigError(f"--resume {path}: not a readable checkpoint: {e}") from None
    if not isinstance(state, dict) or state.get("version") != CHECKPOINT_VERSION:
        raise ConfigError(f"--resume {path}: not a hydraulic_ftc GA checkpoint (version "
                          f"{CHECKPOINT_VERSION})")
    return state


def run_ga(problem=None, options: GaOptions | None = None, evaluator=None,
           checkpoint: str | Path | None = None, resume: str | Path | None = None,
           progress: Callable[[dict], None] | None = None,
           stop_after: int | None = None) -> GaResult:
    """Minimise ``problem``'s cost with a seeded pymoo GA.

    Parameters
    ----------
    problem : GainProblem, EstimatorProblem or AnalyticProblem
        Ignored (may be None) with ``resume``: the checkpoint holds the problem.
    options : GaOptions
        With ``resume``, only ``generations`` (the new total) is taken from it.
    evaluator : backend from :func:`make_evaluator` (default serial).
    checkpoint : path written after every generation (atomically); None = none.
    resume : a checkpoint to continue.
    progress : called after every generation with its record (generation, best and mean
        cost of the population, evaluations, evaluations per second, wall time).
    stop_after : stop after this many generations of this call (simulates an interrupt).
    """
    from pymoo.core.evaluator import Evaluator
    from pymoo.problems.static import StaticProblem

    options = options or GaOptions()
    options.validate()
    if resume is not None:
        state = load_checkpoint(resume)
        problem = state["problem"]
        alg = state["algorithm"]
        history = state["history"]
        best = state["best"]
        options = GaOptions(**{**state["options"].__dict__, "generations": options.generations})
        if options.generations < len(history):
            raise ConfigError(
                f"--generations {options.generations} is fewer than the {len(history)} "
                f"generations the checkpoint {resume} has done; give the new total (>= "
                f"{len(history)})")
    else:
        if problem is None:
            raise ConfigError("run_ga needs a problem (or resume=CHECKPOINT)")
        problem.validate()
        alg = _algorithm(problem, options)
        history = []
        best = {"cost": math.inf, "x": None, "metrics": {}}
    ev = evaluator or SerialEvaluator()
    t_start = time.perf_counter()
    done_here = 0
    while len(history) < options.generations:
        if stop_after is not None and done_here >= stop_after:
            break
        t0 = time.perf_counter()
        pop = alg.ask()
        X = pop.get("X")
        results = ev.map([(problem, x.copy()) for x in X])
        F = np.array([[float(r["cost"])] for r in results])
        Evaluator().eval(StaticProblem(alg.problem, F=F), pop)
        alg.tell(infills=pop)
        wall = time.perf_counter() - t0
        i_best = int(np.argmin(F[:, 0]))
        if F[i_best, 0] < best["cost"]:
            best = {"cost": float(F[i_best, 0]), "x": X[i_best].copy(),
                    "metrics": results[i_best]}
        pf = alg.pop.get("F")[:, 0]
        n_ok = sum(1 for r in results if r.get("status") == "ok")
        rec = {
            "generation": len(history) + 1,
            "evaluations": len(X),
            "evaluations_total": (history[-1]["evaluations_total"] if history else 0) + len(X),
            "ok": n_ok,
            "best_cost": float(np.min(pf)),
            "mean_cost": float(np.mean(pf)),
            "median_cost": float(np.median(pf)),
            "generation_best_cost": float(F[i_best, 0]),
            "wall_s": wall,
            "evaluations_per_s": len(X) / wall if wall > 0 else float("inf"),
        }
        history.append(rec)
        done_here += 1
        if checkpoint is not None:
            save_checkpoint(Path(checkpoint), {
                "version": CHECKPOINT_VERSION, "problem": problem, "options": options,
                "algorithm": alg, "history": history, "best": best,
            })
        if progress is not None:
            progress(rec)
    if checkpoint is not None and done_here == 0 and resume is not None \
            and Path(checkpoint).resolve() != Path(resume).resolve():
        # nothing left to run: the results still come with their checkpoint
        save_checkpoint(Path(checkpoint), {
            "version": CHECKPOINT_VERSION, "problem": problem, "options": options,
            "algorithm": alg, "history": history, "best": best,
        })
    pop = alg.pop
    return GaResult(
        problem=problem, options=options, history=history,
        best_x=np.asarray(best["x"]), best_cost=float(best["cost"]),
        best_metrics=best["metrics"], population_x=pop.get("X").copy(),
        population_f=pop.get("F")[:, 0].copy(),
        evaluations=history[-1]["evaluations_total"] if history else 0,
        wall_s=time.perf_counter() - t_start, evaluator=getattr(ev, "name", "?"),
        n_workers=getattr(ev, "n_workers", 1),
        checkpoint=Path(checkpoint) if checkpoint is not None else None,
    )
