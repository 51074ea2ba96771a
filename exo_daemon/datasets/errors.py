"""The one error a dataset reader raises: a dataset, participant or recording that cannot be read."""


class SourceError(ValueError):
    """A dataset, participant or recording that cannot be read; the message names it."""
