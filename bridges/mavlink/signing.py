"""MAVLink 2 signing keys.

Key file format: the 32-byte secret key, either as exactly 32 raw bytes or as 64
hexadecimal characters (surrounding whitespace and a trailing newline allowed).  Create one
with ``python -c "import os; open('key.bin','wb').write(os.urandom(32))"`` and keep it
private (mode 0600); the same key must be set on the vehicle (ArduPilot: MAVProxy
``signing setup`` / the SETUP_SIGNING message).
"""

from __future__ import annotations

import os
import string

from uavform.errors import ConfigError

KEY_LEN = 32


def parse_signing_key(data: bytes, source: str = "signing key") -> bytes:
    """32 raw bytes, or 64 hex digits → the 32-byte key."""
    if len(data) == KEY_LEN:
        return bytes(data)
    text = data.strip()
    if len(text) == 2 * KEY_LEN and all(chr(c) in string.hexdigits for c in text):
        return bytes.fromhex(text.decode("ascii"))
    raise ConfigError(
        source, f"{len(data)} bytes", "exactly 32 raw bytes or 64 hexadecimal characters"
    )


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """Read a key file (see the module docstring for the format)."""
    try:
        with open(path, "rb") as f:
            data = f.read(4 * KEY_LEN + 1)
    except OSError as exc:
        raise ConfigError("signing_key_file", str(path), f"a readable key file ({exc})") from exc
    return parse_signing_key(data, f"signing_key_file {path}")
