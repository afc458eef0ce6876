"""The one error of recording and reading MCAP files."""


class RecordingError(RuntimeError):
    """The recording can't be written or read (the message names the file or the type)."""
