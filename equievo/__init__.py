"""equievo: TorchRL components for subequivariant morphology-behaviour co-evolution."""

from equievo import keys

__version__ = "0.1.0"

__all__ = ["keys", "__version__"]
