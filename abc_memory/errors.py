"""Errors a user can act on: the CLI prints them as one line, never a traceback."""


class UserError(Exception):
    """Bad input or a bad request: the message names what and why."""


class StoreError(UserError):
    """The memory store cannot be opened or written as asked."""


class InputError(UserError):
    """An input file (video, MCAP, detections, image) is unreadable or invalid."""
