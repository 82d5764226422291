"""Errors that reach the user as one clear line (the CLI turns them into exit code 2)."""

from __future__ import annotations

from pathlib import Path


class HltpError(Exception):
    """Base class of every error hltp raises on purpose; the CLI prints it without traceback."""


class InputError(HltpError):
    """Bad input data: names the file, the row and/or field, and what was expected.

    Args:
        message: what is wrong, e.g. ``"expected a number, got 'abc'"``.
        file: the offending file, if any.
        row: 1-based data row (header not counted) or record index, if known.
        field: the column or attribute name, if known.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        row: int | None = None,
        field: str | None = None,
    ) -> None:
        self.file = None if file is None else str(file)
        self.row = row
        self.field = field
        self.reason = message
        where = []
        if self.file is not None:
            where.append(self.file)
        if row is not None:
            where.append(f"row {row}")
        if field is not None:
            where.append(f"field '{field}'")
        prefix = ": ".join([", ".join(where)]) + ": " if where else ""
        super().__init__(prefix + message)


class ConfigError(HltpError):
    """An invalid option, parameter combination or configuration file."""


class CacheError(HltpError):
    """A prepared-sample cache that is missing, corrupt, or from another version/protocol."""


class CheckpointError(HltpError):
    """A checkpoint that cannot be loaded safely (corrupt, other model version, wrong kind)."""


class ExportError(HltpError):
    """A model that cannot be compiled ahead of time here: no C++ compiler, or a failed
    ``torch.export`` or AOTInductor compilation (:mod:`hltp.models.compiled`)."""


class ModelOutputError(HltpError):
    """A model whose output does not fit the data it was given or the output contract
    (wrong shape, another future length): a mismatch of model and data, not of options."""


class MissingExtraError(HltpError):
    """An optional dependency (an 'extra') is needed but not installed."""

    def __init__(self, package: str, extra: str, purpose: str) -> None:
        super().__init__(f"{purpose} needs the '{package}' package: pip install 'hltp[{extra}]'")


class HltpWarning(UserWarning):
    """A warning of hltp's own: the ``hltp`` command prints it as one line
    (``hltp COMMAND: warning: ...``) on stderr, without the source location."""
