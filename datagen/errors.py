"""Exceptions. Every asset problem is an ``AssetError`` naming the file and the reason."""

from __future__ import annotations

import os


class DatagenError(Exception):
    """Base class of all errors this project raises on purpose."""


class AssetError(DatagenError):
    """A character or motion file cannot be used.

    ``path`` is the offending file, ``reason`` says what is wrong and what was expected.
    """

    def __init__(self, path: str | os.PathLike | None, reason: str):
        self.path = None if path is None else os.fspath(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}" if self.path else reason)

    def __reduce__(self):  # picklable across worker processes
        return (type(self), (self.path, self.reason))


class AssetFormatError(AssetError):
    """The file is not a valid file of its format (truncated, corrupt, wrong magic)."""


class UnsupportedAssetError(AssetError):
    """Valid, but uses something we do not support (e.g. a required glTF extension)."""


class UnsafeAssetError(AssetError):
    """The file asks for something an untrusted file may not (paths outside its folder, ...)."""


class SkinError(AssetError):
    """No skin, or skin weights that cannot be used (NaN, inf, negative, all zero in strict mode)."""


class MotionError(AssetError):
    """A motion clip cannot be parsed or used (bad channel counts, missing frames, ...)."""


class RetargetError(AssetError):
    """A motion cannot be mapped onto a character (no joints in common, ...)."""


class ConfigError(DatagenError):
    """A manifest or command-line value is wrong; the message names the key and what is allowed."""
