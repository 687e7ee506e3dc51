"""The design stages: TorchRL transforms that edit the body before control starts."""
