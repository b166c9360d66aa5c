"""Exception tree of the `agent` package."""


class AgentError(Exception):
    """Base of every error raised by `agent`."""


class ConfigError(AgentError):
    """The agent's configuration is invalid; the message names the field."""


class PerceptionError(AgentError):
    """A frame could not be segmented (degenerate frame)."""


class LinkTimeout(AgentError):
    """The edge server did not acknowledge or answer within the configured bound."""


class MissionAborted(AgentError):
    """The mission was stopped (SIGTERM / shutdown) before it finished."""


class BatteryError(AgentError):
    """The robot did not reach its dock or did not charge within the configured bound."""
