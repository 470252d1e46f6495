"""atnet-rl: TorchRL components for learning a task from video demonstrations with AT-Net."""

__version__ = "0.1.0"
