"""faithpilot: event-camera obstacle avoidance for a small quadrotor (the FAITH method)."""

__version__ = "0.1.0"
