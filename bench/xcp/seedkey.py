"""Seed & key for the bench's XCP slave (GET_SEED / UNLOCK): the algorithm is a plug-in.

With a plug-in the slave starts every session with calibration (the CAL/PAG resource) locked:
DOWNLOAD, SHORT_DOWNLOAD, SET_CAL_PAGE and COPY_CAL_PAGE are refused with ERR_ACCESS_LOCKED until
the master has sent GET_SEED and the right key with UNLOCK (a wrong key ends the session, as the
standard says). Measurement (UPLOAD, DAQ) stays open.

A plug-in is any object with ``key(resource: int, seed: bytes) -> bytes`` (``resource`` the
resource bit, 0x01 for CAL/PAG; ``seed`` the slave's random seed). Name one on the command line as
``--xcp-key MODULE:OBJECT`` (a class is instantiated without arguments, a function is used as
``key``), or use the shipped algorithm with ``--xcp-key hmac:SECRET``:

    key = HMAC-SHA256(SECRET, bytes([resource]) + seed)[:16]

Plug-ins are callable as ``plugin(resource, seed)``, which is the signature pyxcp's
``General.seed_n_key_function`` expects, so the same object unlocks from a pyxcp master.
"""

from __future__ import annotations

import hashlib
import hmac
import importlib
from typing import Any

from bench.config import ConfigError


class HmacSha256Key:
    """The shipped algorithm: the first 16 bytes of HMAC-SHA256(secret, resource byte + seed)."""

    def __init__(self, secret: bytes | str) -> None:
        self.secret = secret.encode() if isinstance(secret, str) else bytes(secret)
        self.__name__ = "hmac_sha256_key"  # (pyxcp logs its seed-and-key function's name)
        if not self.secret:
            raise ConfigError("--xcp-key hmac:SECRET: the secret is empty")

    def key(self, resource: int, seed: bytes) -> bytes:
        return hmac.new(self.secret, bytes([resource & 0xFF]) + bytes(seed), hashlib.sha256).digest()[:16]

    def __call__(self, resource: int, seed: bytes) -> bytes:
        return self.key(resource, seed)


class _FunctionKey:
    def __init__(self, fn) -> None:
        self.fn = fn
        self.__name__ = getattr(fn, "__name__", "key")

    def key(self, resource: int, seed: bytes) -> bytes:
        return bytes(self.fn(resource, seed))

    def __call__(self, resource: int, seed: bytes) -> bytes:
        return self.key(resource, seed)


def load_plugin(spec: str) -> Any:
    """``hmac:SECRET`` or ``MODULE:OBJECT`` -> a plug-in (ConfigError naming what is wrong)."""
    kind, sep, rest = spec.partition(":")
    if not sep or not rest:
        raise ConfigError(f"--xcp-key {spec!r}: use hmac:SECRET or MODULE:OBJECT")
    if kind == "hmac":
        return HmacSha256Key(rest)
    try:
        obj = getattr(importlib.import_module(kind), rest)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"--xcp-key {spec!r}: cannot load {rest!r} from module {kind!r} ({e})") from None
    if isinstance(obj, type):
        obj = obj()
    if hasattr(obj, "key") and callable(obj.key):
        return obj
    if callable(obj):
        return _FunctionKey(obj)
    raise ConfigError(f"--xcp-key {spec!r}: {rest!r} has no key(resource, seed) method and is not callable")
