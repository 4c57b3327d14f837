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

A plug-in is tried when the run starts (:func:`check_plugin`): called with test seeds of the
lengths the slave sends (8 bytes on UDP, 6 on CAN), it must return bytes of 1..255 (the
most one UNLOCK sequence carries); anything else (an exception, another type, an empty or too
long key, e.g. ``os:getcwd``) is a ConfigError before anything is written.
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

    def key(self, resource: int, seed: bytes):
        return self.fn(resource, seed)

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
        try:
            obj = obj()
        except Exception as e:  # noqa: BLE001 - a plug-in's own failure, named
            raise ConfigError(f"--xcp-key {spec!r}: {rest}() failed: {type(e).__name__}: {e}") from None
    return as_plugin(obj, spec)


def as_plugin(obj: Any, spec: str) -> Any:
    """``obj`` (an object with ``key(resource, seed)``, or a function of those) as a checked
    plug-in (:func:`check_plugin`); ConfigError naming ``spec`` otherwise."""
    if hasattr(obj, "key") and callable(obj.key):
        return check_plugin(obj, spec)
    if callable(obj):
        return check_plugin(_FunctionKey(obj), spec)
    raise ConfigError(f"--xcp-key {spec!r}: {obj!r:.60} has no key(resource, seed) method and is not callable")


TEST_SEED_LENGTHS = (8, 6)  # the seeds the slave sends: UDP (8 bytes), CAN (MAX_CTO 8 - 2)
MAX_KEY_BYTES = 255


def check_plugin(plugin: Any, spec: str) -> Any:
    """``plugin`` when its ``key(0x01, seed)`` returns 1..255 bytes for test seeds of the slave's
    lengths; ConfigError naming what it returned otherwise."""
    for n in TEST_SEED_LENGTHS:
        seed = bytes(range(1, n + 1))
        try:
            key = plugin.key(0x01, seed)
        except Exception as e:  # noqa: BLE001 - a plug-in's own failure, named
            raise ConfigError(f"--xcp-key {spec!r}: key(0x01, <{n}-byte seed>) failed: {type(e).__name__}: {e}; a "
                              "plug-in takes (resource: int, seed: bytes) and returns the key as bytes") from None
        if not isinstance(key, (bytes, bytearray, memoryview)):
            raise ConfigError(f"--xcp-key {spec!r}: key(0x01, <{n}-byte seed>) returned {type(key).__name__} "
                              f"{key!r:.60}, not bytes; a plug-in returns the key as bytes")
        if not 1 <= len(key) <= MAX_KEY_BYTES:
            raise ConfigError(f"--xcp-key {spec!r}: key(0x01, <{n}-byte seed>) returned {len(key)} bytes; a key has "
                              f"1..{MAX_KEY_BYTES} bytes (UNLOCK's length is one byte)")
    return plugin
