"""The project's one error type: the bottom of the import order, so any module can raise it."""


class ConfigError(ValueError):
    """A bad config value: the message is one line naming the field, the value and what is allowed."""
