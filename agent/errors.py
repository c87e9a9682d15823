"""The error types a user sees as a single clear line: bad input (flags, config, files), and a
robot that cannot be flown."""


class ConfigError(ValueError):
    """A user-supplied value is wrong; the message names the field and the value."""


class AutopilotError(RuntimeError):
    """A robot's autopilot did not answer, or refused what the agent asked (the message names
    the robot, the request and the answer): the robot is not flown."""
