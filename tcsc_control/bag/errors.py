"""Errors of bag recording and analysis (each names what was wrong and what is allowed)."""
from __future__ import annotations


class BagError(Exception):
    """Base class of the bag errors; the CLI tools print the message and exit non-zero."""


class BagExistsError(BagError, FileExistsError):
    """The output bag path exists and overwriting was not requested (or is not safe)."""


class BagWriteError(BagError):
    """The bag could not be written (storage error, unknown message type, writer closed)."""


class BagReadError(BagError):
    """The bag cannot be read: missing, truncated, corrupted or not a rosbag2 folder/file."""


class BagContentError(BagError):
    """The bag is readable but its content is not what the analysis needs.

    Raised for a bag without the expected topics, a topic with a foreign message type, or
    arrays that do not follow the msg_defs contract (the message names topic and index).
    """
