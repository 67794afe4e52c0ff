"""Where the suite's hand runs execute: a spawn process pool on this machine, or Ray tasks on a local Ray
instance or a cluster (the optional ``softarm[cluster]`` extra).

A run is a pure function of (config, job): the plant, camera noise and scenario all derive from the seed, so
a row does not depend on which process, machine or executor computed it (``tests/test_suite_executors.py``
compares every row). Every executor yields :class:`Outcome` s *as they finish*, in any order; a run that
raises becomes a failed outcome with its traceback instead of ending the suite.

A local Ray instance binds loopback only: Ray resolves ``_node_ip_address="127.0.0.1"`` to this machine's
routable address and its gRPC servers then listen on every interface, so :class:`RayExecutor` also sets
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (Ray's single-machine mode: node address and every server on
127.0.0.1) before Ray is imported, and refuses to go on if the node still reports another address.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import Any, Protocol

from controller.config import Config
from sim.experiments.hand_scenario import HandScenario, run_hand
from sim.runners.vision_lockstep import build_index

RunKey = tuple[int, str, str]
"""(seed, method, policy): what identifies a row of the suite."""

CLUSTER_HINT = "install the cluster extra: pip install 'softarm[cluster]' (Ray and Optuna)"
_INDEX: dict[str, Any] = {}


@dataclass(frozen=True)
class RunJob:
    scenario: HandScenario
    method: str
    policy: str
    params: tuple[tuple[str, Any], ...] = ()
    """Dotted config keys set over the hand experiments' settings (``run_hand(params=...)``)."""
    kill_before_s: float | None = None
    """Also run the scenario with the camera dying this long before this run's closest approach; its metrics
    go into the row as ``camera_killed`` (the vision-lost fallback, issue 20)."""
    kill_camera: str | None = None
    """With ``kill_before_s``: only this camera dies in the twin (the map degrades to the others); None: all."""

    @property
    def key(self) -> RunKey:
        return (self.scenario.seed, self.method, self.policy)


@dataclass(frozen=True)
class Outcome:
    job: RunJob
    row: dict[str, Any] | None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _index_for(cfg: Config) -> Any:
    """The arm depth index, loaded once per process (per robot / camera / grid) and reused by later runs."""
    key = repr((cfg.robot, cfg.camera, cfg.perception))
    if key not in _INDEX:
        _INDEX.clear()
        _INDEX[key] = build_index(cfg)
    return _INDEX[key]


def _metrics(cfg: Config, job: RunJob, sc: HandScenario) -> dict[str, Any]:
    r = run_hand(cfg, sc, job.method, job.policy, _index_for(cfg), keep_trace=False, params=dict(job.params))
    m = {k: v for k, v in r.metrics.items() if k != "iso"}
    m["iso"] = r.metrics["iso"]
    return m


def run_job(cfg: Config, job: RunJob) -> dict[str, Any]:
    """One suite row: seed, method, policy and the run's metrics (``hand_metrics``); with ``kill_before_s``
    the camera-killed twin's metrics as ``camera_killed`` (killed ``kill_before_s`` before this run's
    closest approach, at 0 at the earliest)."""
    m = _metrics(cfg, job, job.scenario)
    row = {"seed": job.scenario.seed, "method": job.method, "policy": job.policy, **m}
    if job.kill_before_s is not None:
        t_kill = max(0.0, float(m["t_min_clearance_s"]) - job.kill_before_s)
        row["camera_killed"] = _metrics(cfg, job, replace(job.scenario, camera_kill_s=t_kill,
                                                          camera_kill_name=job.kill_camera))
    return row


def run_job_safe(cfg: Config, job: RunJob) -> Outcome:
    try:
        return Outcome(job, run_job(cfg, job))
    except Exception:  # noqa: BLE001 - one broken run is reported, the suite goes on
        return Outcome(job, None, traceback.format_exc(limit=8))


class Executor(Protocol):
    name: str

    @property
    def slots(self) -> int:
        """Runs that can execute at once (for the time-left estimate)."""
        ...

    def run(self, cfg: Config, jobs: Sequence[RunJob]) -> Iterator[Outcome]: ...

    def close(self) -> None: ...


class LocalExecutor:
    """``workers`` spawn processes on this machine (1: in this process); the pool is kept across ``run`` calls
    (``softarm tune`` evaluates one trial after another) and every worker loads the depth index once."""

    name = "local"

    def __init__(self, workers: int = 2) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._pool: Any = None

    @property
    def slots(self) -> int:
        return self.workers

    def run(self, cfg: Config, jobs: Sequence[RunJob]) -> Iterator[Outcome]:
        if self.workers == 1:
            for job in jobs:
                yield run_job_safe(cfg, job)
            return
        if self._pool is None:
            self._pool = mp.get_context("spawn").Pool(self.workers)
        yield from self._pool.imap_unordered(partial(run_job_safe, cfg), jobs, chunksize=1)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


def ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


class RayExecutor:
    """Each run a Ray task (1 CPU). ``address=None`` starts a local instance on loopback with ``num_cpus``
    (default: this machine's cores); an address (``auto``, ``HOST:6379``, ``ray://HOST:10001``) joins a cluster
    whose every node then runs tasks (each loads or builds the depth index from its own cache once)."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        if address is None:
            os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before ray is imported: see the module doc
        try:
            import ray
        except ImportError:
            raise RuntimeError(f"--executor ray needs Ray: {CLUSTER_HINT}") from None
        self._ray = ray
        self.address = address
        if address is None:
            ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False,
                     configure_logging=False)
            nodes = {n["NodeManagerAddress"] for n in ray.nodes()}
            if nodes != {"127.0.0.1"}:
                ray.shutdown()
                raise RuntimeError(f"the local Ray instance is not on loopback (node addresses {sorted(nodes)}); "
                                   "was ray imported before RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 could be set?")
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        self._task = ray.remote(num_cpus=1, max_retries=1)(run_job_safe)

    @property
    def slots(self) -> int:
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def run(self, cfg: Config, jobs: Sequence[RunJob]) -> Iterator[Outcome]:
        ray = self._ray
        cfg_ref = ray.put(cfg)
        pending = {self._task.remote(cfg_ref, job): job for job in jobs}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                ref = done[0]
                job = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a worker that died: that run failed, the rest go on
                    yield Outcome(job, None, f"{type(exc).__name__}: {exc}")
        finally:
            for ref in pending:  # interrupted: do not leave the cluster busy with runs nobody will read
                ray.cancel(ref, force=True)

    def close(self) -> None:
        self._ray.shutdown()


def make_executor(kind: str, *, workers: int = 2, address: str | None = None) -> Executor:
    """``local``: a process pool of ``workers``; ``ray``: a local Ray instance of ``workers`` CPUs, or the
    cluster at ``address``."""
    if kind == "local":
        if address is not None:
            raise ValueError("--address is for --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address, num_cpus=None if address else workers)
    raise ValueError(f"executor must be 'local' or 'ray', got {kind!r}")
