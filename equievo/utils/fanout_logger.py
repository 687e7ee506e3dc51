"""One TorchRL logger that writes to several: the CSV logger and any added backends."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from torch import Tensor
from torchrl.record.loggers import Logger


class FanoutLogger(Logger):
    """Sends every call to each of ``loggers``, in order.

    :meth:`log_metrics` hands each backend the whole dict in one call, so a backend that
    keeps a history (W&B) records one step per call, not one per scalar.

    Args:
        loggers: the backends (TorchRL loggers), the CSV logger first.
        exp_name: the run name.
        log_dir: the run's directory.

    Raises:
        ValueError: without any logger.
    """

    def __init__(self, loggers: Sequence[Logger], exp_name: str, log_dir: str) -> None:
        if not loggers:
            raise ValueError("FanoutLogger: expected at least one logger, got none.")
        self.loggers = tuple(loggers)
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self) -> tuple:
        return tuple(sink.experiment for sink in self.loggers)

    def get(self, kind: type[Logger]) -> Logger | None:
        """The first backend of type ``kind`` (e.g. ``WandbLogger``), ``None`` if there is none."""
        return next((sink for sink in self.loggers if isinstance(sink, kind)), None)

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        for sink in self.loggers:
            sink.log_scalar(name, value, step=step)

    def log_metrics(self, metrics: Mapping[str, Any], step: int | None = None, *, keys_sep: str = "/") -> dict:
        result: dict = {}
        for sink in self.loggers:
            result = sink.log_metrics(dict(metrics), step=step, keys_sep=keys_sep)
        return result

    def log_video(self, name: str, video: Tensor, step: int | None = None, **kwargs) -> None:
        for sink in self.loggers:
            sink.log_video(name, video, step=step, **kwargs)

    def log_hparams(self, cfg: Mapping[str, Any]) -> None:
        for sink in self.loggers:
            sink.log_hparams(cfg)

    def log_histogram(self, name: str, data: Sequence, **kwargs) -> None:
        for sink in self.loggers:
            sink.log_histogram(name, data, **kwargs)

    def flush(self, timeout: float | None = None) -> None:
        for sink in self.loggers:
            sink.flush(timeout)

    def shutdown(self, timeout: float | None = None) -> None:
        for sink in self.loggers:
            sink.shutdown(timeout)
        self._service_shutdown = True

    def __repr__(self) -> str:
        return f"FanoutLogger({', '.join(type(s).__name__ for s in self.loggers)})"
