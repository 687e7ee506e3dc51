"""One registry of the task envs, as brax's: ``get_environment(name, **kwargs)`` builds one.

Every script builds its env through it (``equievo.collectors.make_task_env`` reads the
config and calls :func:`get_environment`); a new task registers its class with
:func:`register_environment` and is then selectable by name.
"""

from __future__ import annotations

from torchrl.envs import EnvBase

from equievo.envs.tasks.navigation.ant import AntNavigation
from equievo.envs.tasks.navigation.humanoid import HumanoidNavigation
from equievo.envs.tasks.sumo.env import AntsSumo

_ENVIRONMENTS: dict[str, type[EnvBase]] = {
    "ant_navigation": AntNavigation,
    "humanoid_navigation": HumanoidNavigation,
    "ants_sumo": AntsSumo,
}


def register_environment(name: str, env_class: type[EnvBase]) -> None:
    """Adds (or replaces) the task ``name``.

    Raises:
        TypeError: ``env_class`` is not a TorchRL ``EnvBase`` subclass.
    """
    if not (isinstance(env_class, type) and issubclass(env_class, EnvBase)):
        raise TypeError(f"register_environment({name!r}): expected an EnvBase subclass, got {env_class!r}")
    _ENVIRONMENTS[name] = env_class


def environment_names() -> list[str]:
    """The registered task names, sorted."""
    return sorted(_ENVIRONMENTS)


def environment_class(name: str) -> type[EnvBase]:
    """The env class of task ``name``.

    Raises:
        ValueError: naming ``task.name`` when no task of that name is registered.
    """
    if name not in _ENVIRONMENTS:
        raise ValueError(f"task.name: no environment for {name!r}; choose one of {environment_names()}.")
    return _ENVIRONMENTS[name]


def get_environment(name: str, **kwargs) -> EnvBase:
    """Builds task ``name`` with its constructor arguments ``kwargs``."""
    return environment_class(name)(**kwargs)


__all__ = ["environment_class", "environment_names", "get_environment", "register_environment"]
