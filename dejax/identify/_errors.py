"""The exception raised for input that cannot be identified from."""


class IdentificationError(ValueError):
    """Input that cannot be identified from: bad data, unknown parameter names, a bad start."""
