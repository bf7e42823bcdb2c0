"""The one exception type of the protocols package."""


class ProtocolError(ValueError):
    """Bytes, a field or a file cannot be decoded or encoded; the message says which and why.

    Every codec in ``protocols`` raises this, and only this, on bad input: callers catch one type.
    """
