"""The configuration error every loader raises.  Kept alone so that anything may raise it
(the key-file loader in ``companion.link.signing``, the CLIs) without importing the loader."""

from __future__ import annotations

from pathlib import Path


class ConfigError(Exception):
    """A configuration mistake; ``str()`` is the message to show the user.

    It names the file, the key (dotted path, list items as ``[i]``) and what was expected.
    """

    def __init__(self, file: str | Path, key: str, message: str) -> None:
        self.file, self.key, self.message = str(file), key, message
        where = f"{self.file}: {key}: " if key else f"{self.file}: "
        super().__init__(where + message)
