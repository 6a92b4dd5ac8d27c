"""The bag layer's errors: each says what is wrong with which path."""


class BagError(ValueError):
    """A bag that cannot be read, written or repaired as asked (nothing was changed)."""


class NotABagError(BagError):
    """A directory that holds no MCAP bag, or a file that is not MCAP."""
