"""Exceptions sdtrack raises at its boundary (API arguments, configuration files)."""

from __future__ import annotations


class SdtrackError(Exception):
    """Base class of sdtrack's own errors."""


class ParameterError(SdtrackError, ValueError):
    """A parameter is out of its allowed range; the message names it and the range."""


class ConfigError(SdtrackError, ValueError):
    """A configuration file is malformed or holds an invalid value."""


class SingularFlatOutputError(SdtrackError, ValueError):
    """The flat velocity vanishes where a flatness map needs it to be non-zero."""
