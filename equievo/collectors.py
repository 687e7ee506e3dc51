"""Collection for a training run: the task env factory, the device, the local or Ray collector.

``collector.kind`` picks the collector:

- ``local``: one TorchRL :class:`~torchrl.collectors.Collector` stepping one batched env of
  ``collector.num_envs`` scenes in this process.
- ``ray``: TorchRL's :class:`~torchrl.collectors.distributed.RayCollector` in sync mode,
  ``collector.workers`` remote collectors, each stepping ``num_envs / workers`` scenes for
  ``frames_per_batch / workers`` frames. Every batch is merged back into the local
  layout ``[num_envs, T]`` (worker ``w`` holds scenes ``w * B_w ... (w + 1) * B_w - 1``),
  so the training loop is the same for both kinds.

Workers build their env from :class:`TaskEnvFactory`, a picklable ``(cfg, num_envs,
seed)`` record that calls :func:`make_task_env` (this module, so the library, not the
examples directory, is what a worker imports: a worker needs ``equievo`` installed,
``pip install equievo[ray]`` on every node, or shipped with Ray's
``runtime_env={"py_modules": [equievo]}``). Each worker's env gets its own seed
(:func:`worker_seeds`), which also seeds the worker's torch generator (the policy's
sampling there).

Physics stays on the CPU. The networks, the loss and the update run on the top-level
``device`` (:func:`resolve_device`); the local collector runs the policy there and stores
the batch there (``policy_device`` / ``storing_device``, ``env_device="cpu"``). Ray
workers run a CPU copy of the policy (they ask Ray for CPUs only); the batch is moved to
``device`` on arrival and :meth:`RayTaskCollector.update_policy_weights_` copies the
trained weights into that copy before TorchRL pushes them to the workers.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import logging
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.collectors.distributed import RayCollector
from torchrl.envs import Compose, TransformedEnv

from equievo.configs import AntsSumoConfig, Config, ConfigError, HumanoidNavigationConfig
from equievo.envs.morphology.design_ops import AttributeBounds, HipTemplate
from equievo.envs.registry import get_environment
from equievo.envs.stages.attribute import AttributeStage
from equievo.envs.stages.structure import StructureStage
from equievo.envs.stages.sumo_attribute import SumoAttributeStage
from equievo.envs.tasks.sumo.outcome import SumoRewardWeights

log = logging.getLogger(__name__)

#: Where the env steps: MuJoCo runs on the CPU whatever ``device`` the networks use.
ENV_DEVICE = torch.device("cpu")
#: The message of a missing ``ray`` with ``collector.kind=ray``.
RAY_MISSING = "collector.kind='ray' needs the ray package: pip install equievo[ray]"
#: TorchRL's trajectory ids in a collected batch (TorchRL's key, not one of equievo's).
TRAJ_IDS = ("collector", "traj_ids")
#: How long the driver waits for the workers to join the weight-sync process group.
#: TorchRL 0.14.1 waits 60 s (``torchrl.weight_update._ray._DIST_TIMEOUT``, no argument),
#: less than a worker's start-up on a loaded 2-core machine (imports alone 25 s each,
#: measured); CI failed on it with ``DistStoreError: wait timeout after 60000ms``.
WEIGHT_SYNC_TIMEOUT = datetime.timedelta(minutes=10)


def make_task_env(cfg: Config, num_envs: int, seed: int, evolve: bool | None = None) -> TransformedEnv:
    """The task env of ``task.name`` (:mod:`equievo.envs.registry`), with the design stages
    in front of it when the method evolves.

    Args:
        cfg: the run's config (``task.*``, ``method.evolve``, ``collector.num_threads``).
        num_envs: scenes stepped together (the env's batch size).
        seed: the env's seed.
        evolve: whether the design stages run (default ``method.evolve``; Ants Sumo passes
            whether either side evolves).

    Raises:
        ValueError: naming ``task.name`` when no environment of that name is registered.
    """
    t = cfg.task
    evolve = cfg.method.evolve if evolve is None else evolve
    base = get_environment(t.name, **task_env_kwargs(cfg, num_envs, seed, evolve))
    bounds = AttributeBounds(
        bone=tuple(t.bone_bound),
        bone_plane=t.bone_plane,
        radius=tuple(t.radius_bounds),
        gear=tuple(t.gear_bounds),
        size_scale=t.size_scale,
        gear_scale=t.gear_scale,
        frozen_nodes=tuple(t.frozen_nodes) if isinstance(t, HumanoidNavigationConfig) else (),
        freeze_first_child=bool(t.structure_rules()["freeze_first_child"]) and t.structure_steps > 0,
    )
    stages = []
    if isinstance(t, AntsSumoConfig):
        if evolve and t.attribute_steps > 0:
            stages.append(SumoAttributeStage(t.attribute_steps, mode=t.attribute_mode, bounds=bounds))
        return TransformedEnv(base, Compose(*stages))
    if evolve and t.structure_steps > 0:
        hip = HipTemplate(hinges=t.hip_hinges)
        stages.append(
            StructureStage(t.structure_steps, hip=hip, masked=t.mask_structure_choices, **t.structure_rules())
        )
    if evolve and t.attribute_steps > 0:
        stages.append(AttributeStage(t.attribute_steps, mode=t.attribute_mode, bounds=bounds))
    return TransformedEnv(base, Compose(*stages))


def task_env_kwargs(cfg: Config, num_envs: int, seed: int, evolve: bool) -> dict[str, Any]:
    """The constructor arguments of ``task.name``'s env: the task section's env fields by
    name (:meth:`~equievo.configs.task.TaskConfig.env_arguments`; Ants Sumo's reward weights
    as its ``SumoRewardWeights``), the morphology, the batch, the threads and the seed."""
    t = cfg.task
    kwargs = t.env_arguments()
    weights = t.reward_weights() if isinstance(t, AntsSumoConfig) else None
    if weights is not None:
        kwargs["weights"] = SumoRewardWeights(**weights)
    return {
        "batch_size": [num_envs],
        "morphology": t.initial_morphology if evolve else t.fixed_morphology,
        **kwargs,
        "num_threads": cfg.collector.num_threads,
        "seed": seed,
    }


@dataclasses.dataclass(frozen=True)
class TaskEnvFactory:
    """A picklable env constructor for remote workers: ``make_task_env(cfg, num_envs, seed)``.

    Attributes:
        cfg: the run's config.
        num_envs: scenes of this worker's env.
        seed: this worker's env seed.
        seed_process: also seed the calling process's torch generator with ``seed`` (a
            Ray worker's own process: its policy samples from that generator).
    """

    cfg: Config
    num_envs: int
    seed: int
    seed_process: bool = False

    def __call__(self) -> TransformedEnv:
        if self.seed_process:
            torch.manual_seed(self.seed)
        return make_task_env(self.cfg, self.num_envs, self.seed)


def worker_seeds(seed: int, workers: int) -> list[int]:
    """Distinct env seeds of ``workers`` remote workers, spawned from the run's ``seed``
    (NumPy's ``SeedSequence``: independent streams, the same for the same ``seed``)."""
    return [
        int(child.generate_state(1, np.uint64)[0] >> np.uint64(1))
        for child in np.random.SeedSequence(seed).spawn(workers)
    ]


def resolve_device(name: str) -> torch.device:
    """The torch device of the networks, the loss and the update from the ``device`` field.

    Args:
        name: ``cpu``, ``cuda`` or ``cuda:<index>``, or ``auto`` (``cuda`` when CUDA is
            available, else ``cpu``).

    Raises:
        ConfigError: naming ``device`` when the name is not a device or CUDA is asked for
            and not available.
    """
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError) as error:
        raise ConfigError(f"device: expected 'cpu', 'auto', 'cuda' or 'cuda:<index>', got {name!r}.") from error
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if device.index is not None and device.index >= count or count == 0:
            raise ConfigError(
                f"device: {name!r} asked for, but this machine has {count} CUDA devices; use device=cpu or device=auto."
            )
    elif device.type != "cpu":
        raise ConfigError(f"device: expected 'cpu', 'auto', 'cuda' or 'cuda:<index>', got {name!r}.")
    return device


def make_collector(cfg: Config, env, policy, iterations: int, device: torch.device | str = "cpu"):
    """The collector of ``collector.kind``: one batch ``[num_envs, T]`` per iteration, every
    env restarted at each batch, ``iterations`` batches.

    Args:
        cfg: the run's config (``collector.*``).
        env: the local env (``kind=local``; Ray workers build their own from ``cfg``).
        policy: the actor, on ``device``.
        iterations: batches to collect.
        device: where the policy runs and the batch is stored (the env stays on the CPU).

    Returns:
        A TorchRL ``Collector`` or a :class:`RayTaskCollector`.
    """
    c = cfg.collector
    if c.kind == "ray":
        return make_ray_collector(cfg, policy, iterations, device)
    return Collector(
        env,
        policy,
        frames_per_batch=c.frames_per_batch,
        total_frames=c.frames_per_batch * iterations,
        reset_at_each_iter=True,
        auto_register_policy_transforms=False,
        env_device=ENV_DEVICE,
        policy_device=device,
        storing_device=device,
    )


def ray_init_config(cfg: Config) -> dict[str, Any]:
    """``ray.init`` arguments: attach to ``collector.ray_address`` or start a local Ray.

    Workers' output stays in Ray's session logs (``log_to_driver=False``: Ray would
    prefix every forwarded line with the remote collector's whole multi-line repr); their
    exceptions still reach this process.
    """
    return {
        "address": cfg.collector.ray_address or None,
        "include_dashboard": False,
        "ignore_reinit_error": True,
        "log_to_driver": False,
        "configure_logging": False,
    }


def make_ray_collector(cfg: Config, policy, iterations: int, device: torch.device | str = "cpu") -> RayTaskCollector:
    """A sync :class:`RayTaskCollector` of ``collector.workers`` remote collectors.

    Attaches to a running Ray (``ray.init`` already called, e.g. by a test) or to
    ``collector.ray_address``, else starts a local one, which the collector's ``shutdown``
    stops again.

    Raises:
        ImportError: naming ``pip install equievo[ray]`` when ray is not installed.
    """
    try:
        import ray  # noqa: F401  (here, not at the top: ray is optional, the ray extra)
    except ImportError as error:
        raise ImportError(RAY_MISSING) from error
    c = cfg.collector
    per_worker = c.num_envs // c.workers
    factories = [TaskEnvFactory(cfg, per_worker, s, seed_process=True) for s in worker_seeds(cfg.seed, c.workers)]
    log.info(
        "Ray collector: %d workers x %d envs x %d steps, %s CPUs each, address %r",
        c.workers,
        per_worker,
        c.frames_per_env,
        c.worker_cpus,
        c.ray_address or "local",
    )
    return RayTaskCollector(
        factories,
        policy,
        frames_per_batch=c.frames_per_batch,
        total_frames=c.frames_per_batch * iterations,
        reset_at_each_iter=True,
        device=device,
        ray_init_config=ray_init_config(cfg),
        remote_configs={"num_cpus": c.worker_cpus},
    )


def merge_workers(batch: TensorDictBase) -> TensorDictBase:
    """``[W, B_w, T]`` (one slice per worker) -> ``[W * B_w, T]``, the local layout.

    Trajectory ids restart at 0 in each worker; they are offset so that they stay
    distinct across workers, as the local collector's are across its envs.
    """
    if batch.batch_dims != 3:
        raise ValueError(f"RayTaskCollector: expected a batch [workers, envs, T], got {tuple(batch.batch_size)}.")
    workers, envs, steps = batch.batch_size
    traj = batch.get(TRAJ_IDS, None)
    if traj is not None:
        span = traj.flatten(1).max(dim=1).values + 1
        offset = torch.cumsum(span, 0) - span
        batch.set(TRAJ_IDS, traj + offset.view(workers, 1, 1))
    return batch.reshape(workers * envs, steps)


class CollectorWorkerError(RuntimeError):
    """A collector worker that died mid-collection (the batch is lost)."""


def dead_worker_message(workers: list, error: BaseException) -> str:
    """Names the dead worker of ``workers`` (Ray actor handles) that ``error`` (a Ray
    ``RayActorError``) reports, by index, actor id and Ray's reason."""
    actor_id = getattr(error, "actor_id", None)
    ids = [handle._actor_id.hex() for handle in workers]
    index = ids.index(actor_id) if actor_id in ids else None
    which = f"worker {index} of {len(workers)}" if index is not None else f"a worker of {len(workers)}"
    reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return (
        f"Ray collector {which} (actor {actor_id}) died during collection: {reason} The batch is lost and "
        "no worker replaces it: the run stops here; continue it from its last checkpoint with resume=auto."
    )


class RayTaskCollector(RayCollector):
    """TorchRL's sync ``RayCollector`` over task-env workers, yielding the local layout.

    Each batch is merged from ``[workers, B_w, T]`` into ``[workers * B_w, T]``
    (:func:`merge_workers`) and moved to ``device``. The workers run a CPU copy of the
    policy; :meth:`update_policy_weights_` copies the trained policy's parameters and
    buffers (normalisers included) into it, then TorchRL sends them to every worker.

    Args:
        create_env_fn: one picklable env constructor per worker (:class:`TaskEnvFactory`).
        policy: the trained policy (any device).
        frames_per_batch: frames of one merged batch (a multiple of the worker count).
        total_frames: frames over the whole run.
        reset_at_each_iter: restart every env at each batch.
        device: where the merged batch is stored.
        ray_init_config: ``ray.init`` arguments when Ray is not running yet.
        remote_configs: Ray resources of each worker (``{"num_cpus": ...}``).
    """

    def __init__(
        self,
        create_env_fn: list,
        policy: torch.nn.Module,
        *,
        frames_per_batch: int,
        total_frames: int,
        reset_at_each_iter: bool = True,
        device: torch.device | str = "cpu",
        ray_init_config: Mapping[str, Any] | None = None,
        remote_configs: Mapping[str, Any] | None = None,
    ) -> None:
        self._trained_policy = policy
        self._storing = torch.device(device)
        with _weight_sync_timeout(WEIGHT_SYNC_TIMEOUT):
            self._start(
                create_env_fn,
                policy,
                frames_per_batch,
                total_frames,
                reset_at_each_iter,
                ray_init_config,
                remote_configs,
            )

    def _start(
        self, create_env_fn, policy, frames_per_batch, total_frames, reset_at_each_iter, ray_init_config, remote_configs
    ) -> None:
        """TorchRL's construction (workers, weight-sync group), then the first weight push."""
        super().__init__(
            create_env_fn,
            _policy_copy(policy),
            frames_per_batch=frames_per_batch,
            total_frames=total_frames,
            reset_at_each_iter=reset_at_each_iter,
            env_device=ENV_DEVICE,
            policy_device=ENV_DEVICE,
            storing_device=ENV_DEVICE,
            collector_class=Collector,
            collector_kwargs={"auto_register_policy_transforms": False},
            sync=True,
            postproc=self._merge,
            ray_init_config=dict(ray_init_config or {}),
            remote_configs=dict(remote_configs or {}),
        )
        self.update_policy_weights_()  # the workers start from the trained policy's weights

    def _merge(self, batch: TensorDictBase) -> TensorDictBase:
        return merge_workers(batch).to(self._storing)

    def iterator(self) -> Iterator[TensorDictBase]:
        """TorchRL's batches; a worker that dies (``RayActorError``) stops the collection with
        a :class:`CollectorWorkerError` naming it (no replacement worker: the batch is lost,
        and the run continues from its last checkpoint with ``resume=auto``)."""
        from ray.exceptions import RayActorError  # here, not at the top: ray is optional (the ray extra)

        try:
            yield from super().iterator()
        except RayActorError as error:
            raise CollectorWorkerError(dead_worker_message(self.remote_collectors, error)) from error

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """Copies the trained policy into the workers' CPU copy, then pushes it to every
        worker (TorchRL's Ray weight sync); arguments as TorchRL's."""
        if not args and not kwargs:
            TensorDict.from_module(self.policy).data.update_(TensorDict.from_module(self._trained_policy).data)
        with _weight_sync_timeout(WEIGHT_SYNC_TIMEOUT):  # in case TorchRL joins the workers lazily
            super().update_policy_weights_(*args, **kwargs)


@contextlib.contextmanager
def _weight_sync_timeout(timeout: datetime.timedelta) -> Iterator[None]:
    """Raises TorchRL's Ray weight-sync timeout for the block (restored after it).

    The driver creates the weight-sync store and process group inside the block, with
    this timeout, so every later push keeps it; the workers' own waits are on keys the
    driver has already written by the time they look.
    """
    # A private module (0.14.1 has no public setting for the timeout), imported here so that a torchrl
    # without it breaks only the Ray weight sync, not every import of equievo.collectors.
    from torchrl.weight_update import _ray as torchrl_ray_sync

    previous = torchrl_ray_sync._DIST_TIMEOUT
    torchrl_ray_sync._DIST_TIMEOUT = max(previous, timeout)
    try:
        yield
    finally:
        torchrl_ray_sync._DIST_TIMEOUT = previous


def _policy_copy(policy: torch.nn.Module) -> torch.nn.Module:
    """A CPU copy of ``policy`` for the workers (the trained one may live on a GPU)."""
    mirror = copy.deepcopy(policy).to(ENV_DEVICE)
    mirror.requires_grad_(False)
    return mirror
