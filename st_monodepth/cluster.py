"""Training on several hosts: the cluster of ``TF_CONFIG``, checked before TensorFlow joins it,
and who writes what in the run folder.

``train.strategy: multiworker`` runs one process per host (a *task*); every task has the same
``TF_CONFIG`` cluster and its own ``task``::

    {"cluster": {"chief": ["host0:2222"], "worker": ["host1:2222", "host2:2222"]},
     "task": {"type": "worker", "index": 0}}

Workers are numbered the way TensorFlow numbers them (``id_in_cluster``): the chief is 0, then
the ``worker`` job in order (without a chief, ``worker`` 0 is the chief). Only the chief writes
the run folder's files; every task saves checkpoints, because TensorFlow's multi-worker rules
want every task to take part in a save, but a worker saves into its own scratch folder
(:func:`checkpoint_dir`) that is deleted after every save, and every task restores from the
chief's ``RUN/checkpoints``: the run folder must be on a file system all hosts see to resume.

Joining the cluster happens inside TensorFlow's C++ runtime and waits forever for a task that
never starts, holding the interpreter (no Python thread or signal handler runs) and ignoring
SIGTERM (TensorFlow takes it as a preemption notice). :func:`join_cluster` therefore bounds the
wait with a watchdog *process* (``python -m st_monodepth.cluster --watch PID SECONDS``) that
names the tasks that do not answer and kills the waiting process.
"""
from __future__ import annotations

import errno
import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

# The jobs MultiWorkerMirroredStrategy trains with, in TensorFlow's worker-id order.
TRAINING_JOBS = ("chief", "worker")
_PROBE_TIMEOUT_S = 2.0


class ClusterConfigError(ValueError):
    """A ``TF_CONFIG`` that does not describe a cluster this trainer can join."""


@dataclass(frozen=True)
class ClusterTask:
    """This process's place in the cluster: every address by job, and its own job and index."""
    cluster: dict[str, tuple[str, ...]]
    task_type: str
    task_index: int

    @property
    def addresses(self) -> list[tuple[str, int, str]]:
        """``(job, index, address)`` of every training task, in worker-id order."""
        return [(job, i, a) for job in TRAINING_JOBS for i, a in enumerate(self.cluster.get(job, ()))]

    @property
    def worker_id(self) -> int:
        return [(j, i) for j, i, _ in self.addresses].index((self.task_type, self.task_index))

    @property
    def num_workers(self) -> int:
        return len(self.addresses)

    @property
    def address(self) -> str:
        return self.cluster[self.task_type][self.task_index]


def _split_address(address: str, where: str) -> tuple[str, int]:
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ClusterConfigError(f"TF_CONFIG {where} is {address!r}, not HOST:PORT "
                                 "(e.g. \"10.0.0.1:2222\")")
    return host, int(port)


def parse_tf_config(text: str | None) -> ClusterTask:
    """Validate the ``TF_CONFIG`` text; every error names the key that is wrong."""
    if text is None or not text.strip():
        raise ClusterConfigError(
            "train.strategy=multiworker needs the TF_CONFIG environment variable: a JSON object "
            "with the \"cluster\" (job -> list of HOST:PORT) and this process's \"task\" "
            "(type, index); see README, 'Training on several machines'")
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ClusterConfigError(f"TF_CONFIG is not valid JSON: {e.msg} at line {e.lineno} "
                                 f"column {e.colno}: {text[:200]!r}") from None
    if not isinstance(d, dict) or not isinstance(d.get("cluster"), dict):
        raise ClusterConfigError("TF_CONFIG has no \"cluster\" object (job -> list of HOST:PORT)")
    if not isinstance(d.get("task"), dict):
        raise ClusterConfigError("TF_CONFIG has no \"task\" object ({\"type\": ..., \"index\": ...})")
    cluster: dict[str, tuple[str, ...]] = {}
    for job, addresses in d["cluster"].items():
        if job not in TRAINING_JOBS:
            raise ClusterConfigError(
                f"TF_CONFIG cluster job {job!r} is not supported by multiworker training "
                f"(jobs: {', '.join(TRAINING_JOBS)}; no parameter servers or evaluators)")
        if not isinstance(addresses, list) or not addresses:
            raise ClusterConfigError(f"TF_CONFIG cluster.{job} must be a non-empty list of "
                                     f"HOST:PORT, got {addresses!r}")
        for i, a in enumerate(addresses):
            if not isinstance(a, str):
                raise ClusterConfigError(f"TF_CONFIG cluster.{job}[{i}] is {a!r}, not HOST:PORT")
            _split_address(a, f"cluster.{job}[{i}]")
        cluster[job] = tuple(addresses)
    if len(cluster.get("chief", ())) > 1:
        raise ClusterConfigError(f"TF_CONFIG cluster.chief lists {len(cluster['chief'])} "
                                 "addresses; there is one chief")
    if not cluster:
        raise ClusterConfigError("TF_CONFIG cluster lists no chief and no worker")
    every = [a for job in TRAINING_JOBS for a in cluster.get(job, ())]
    twice = sorted({a for a in every if every.count(a) > 1})
    if twice:
        raise ClusterConfigError(f"TF_CONFIG cluster lists {', '.join(twice)} more than once")
    task_type, task_index = d["task"].get("type"), d["task"].get("index")
    if task_type not in cluster:
        raise ClusterConfigError(f"TF_CONFIG task.type is {task_type!r}; the cluster has the "
                                 f"jobs {sorted(cluster)}")
    if isinstance(task_index, bool) or not isinstance(task_index, int) or not (
            0 <= task_index < len(cluster[task_type])):
        raise ClusterConfigError(f"TF_CONFIG task.index is {task_index!r}; cluster.{task_type} "
                                 f"has {len(cluster[task_type])} address(es), so it must be "
                                 f"0..{len(cluster[task_type]) - 1}")
    return ClusterTask(cluster, task_type, task_index)


def check_port_free(task: ClusterTask) -> None:
    """Refuse to start when this task's port is taken: TensorFlow would abort the process."""
    _, port = _split_address(task.address, f"cluster.{task.task_type}[{task.task_index}]")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("", port))
        except OSError as e:
            if e.errno != errno.EADDRINUSE:
                raise
            raise ClusterConfigError(
                f"port {port} of this task ({task.task_type} {task.task_index} at "
                f"{task.address} in TF_CONFIG) is already in use on this machine: another "
                "process, or an earlier run still alive, holds it") from None


def _answers(address: str) -> bool:
    host, port = _split_address(address, "address")
    try:
        with socket.create_connection((host, port), timeout=_PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


def assembly_timeout_message(task: ClusterTask, timeout_s: float) -> str:
    """Why the cluster did not assemble: the tasks whose address does not accept connections."""
    silent = [f"{job} {i} at {a}" for job, i, a in task.addresses
              if (job, i) != (task.task_type, task.task_index) and not _answers(a)]
    head = (f"the cluster did not assemble within train.cluster_timeout_s={timeout_s:g} s "
            f"({task.task_type} {task.task_index} at {task.address} waited for "
            f"{task.num_workers - 1} other task(s))")
    if silent:
        return (f"{head}: no answer from {', '.join(silent)} (not started, crashed, or a wrong "
                "address in TF_CONFIG)")
    return (f"{head}: every address answers, so some task was started with a different "
            "TF_CONFIG cluster, or with a strategy other than multiworker")


def join_cluster(task: ClusterTask, timeout_s: float | None):
    """Build the ``MultiWorkerMirroredStrategy`` of ``task`` (from ``TF_CONFIG``); if the cluster
    has not assembled after ``timeout_s``, the watchdog names the missing tasks on stderr and
    kills this process."""
    import tensorflow as tf
    if timeout_s is None or not timeout_s > 0:
        raise ClusterConfigError(f"train.cluster_timeout_s must be > 0, got {timeout_s}")
    check_port_free(task)
    watchdog = subprocess.Popen([sys.executable, "-m", "st_monodepth.cluster", "--watch",
                                 str(os.getpid()), str(timeout_s)], stdin=subprocess.PIPE)
    try:
        # Returns once every task has connected (the coordination service's registration
        # barrier); from then on a task that dies makes the others' collectives fail with
        # UnavailableError after the service's heartbeat timeout.
        strategy = tf.distribute.MultiWorkerMirroredStrategy()
    finally:
        watchdog.stdin.close()          # end of input: the watchdog exits
        watchdog.wait()
    return strategy


def watch(pid: int, timeout_s: float) -> int:
    """The watchdog's side: wait for the end of stdin (the cluster assembled) up to
    ``timeout_s``, else explain on stderr and kill ``pid``."""
    if select.select([sys.stdin], [], [], timeout_s)[0]:
        return 0
    task = parse_tf_config(os.environ.get("TF_CONFIG"))
    sys.stderr.write(f"error: {assembly_timeout_message(task, timeout_s)}\n")
    sys.stderr.flush()
    os.kill(pid, signal.SIGKILL)
    return 1


def multiworker_strategy(timeout_s: float | None):
    """The strategy of the ``TF_CONFIG`` environment (validated first, see the module doc)."""
    return join_cluster(parse_tf_config(os.environ.get("TF_CONFIG")), timeout_s)


# ------------------------------------------------------------------------------------------
# Who writes what
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Role:
    """This process's part in a training run: worker ``worker_id`` of ``num_workers``."""
    worker_id: int
    num_workers: int

    @property
    def is_chief(self) -> bool:
        return self.worker_id == 0


def role_of(strategy) -> Role:
    """The role under ``strategy``: a single-host strategy is its own chief."""
    resolver = getattr(strategy, "cluster_resolver", None)
    spec = resolver.cluster_spec().as_dict() if resolver is not None else {}
    if not spec:
        return Role(0, 1)
    task = ClusterTask({j: tuple(a) for j, a in spec.items() if j in TRAINING_JOBS},
                       resolver.task_type, int(resolver.task_id))
    return Role(task.worker_id, task.num_workers)


def agree_on_step(strategy, role: Role, step: int, checkpoints: Path) -> None:
    """Refuse to train on when the workers restored different steps: a worker that cannot see
    the chief's checkpoints would start again from step 0."""
    import tensorflow as tf

    @tf.function
    def sums(s):
        # ReduceOp has no MIN/MAX: every step is equal iff n * sum(s^2) == sum(s)^2.
        ctx = tf.distribute.get_replica_context()
        return ctx.all_reduce(tf.distribute.ReduceOp.SUM, tf.stack([s, s * s]))
    total, squares = (float(v) for v in strategy.experimental_local_results(
        strategy.run(sums, args=(tf.constant(step, tf.float64),)))[0])
    n = strategy.num_replicas_in_sync
    if n * squares != total ** 2:
        raise RuntimeError(f"the workers restored different steps (this is worker "
                           f"{role.worker_id}, at step {step}; the mean over the replicas is "
                           f"{total / n:g}): {checkpoints} must be on a file system every host sees")


def lost_cluster_error(role: Role, step: int, message: str, last_checkpoint: str | None) -> RuntimeError:
    """The error of a task whose peer stopped during ``step`` (TensorFlow's UnavailableError
    ``message``), saying how to go on."""
    # TensorFlow's first two lines say which task and why; the rest is its op trace.
    why = re.sub(r"\{\{.*?\}\}\s*", "", " ".join(message.splitlines()[:2]))[:300]
    return RuntimeError(f"worker {role.worker_id} lost the cluster during step {step}: another "
                        f"task stopped ({why}). Restart every task with --resume to continue "
                        f"from the last checkpoint, {last_checkpoint}")


def checkpoint_dir(run_dir: str | os.PathLike, role: Role) -> Path:
    """Where this process's checkpoint manager writes: the chief ``RUN/checkpoints``, a worker
    a scratch folder of its own, deleted after every save (:func:`scratch_dir`)."""
    run_dir = Path(run_dir)
    return run_dir / "checkpoints" if role.is_chief else scratch_dir(run_dir, role) / "checkpoints"


def scratch_dir(run_dir: str | os.PathLike, role: Role) -> Path:
    if role.is_chief:
        raise ValueError("the chief writes the run folder itself and has no scratch folder")
    return Path(run_dir) / f".worker-{role.worker_id}-scratch"


if __name__ == "__main__":
    if len(sys.argv) != 4 or sys.argv[1] != "--watch":
        sys.exit("usage: python -m st_monodepth.cluster --watch PID SECONDS")
    sys.exit(watch(int(sys.argv[2]), float(sys.argv[3])))
