"""torchrl-teleop: TorchRL components for RL under teleoperation time delays."""

__version__ = "0.1.0"
