"""
Signed runs: an HMAC-SHA256 over what a run is, made by the learner and checked by the server.

The message is a run's name, the SHA-256 of every file its summary.json lists and the SHA-256 of
its config.yaml, as canonical JSON. Whoever can write ``policy_server.actor_dir`` but cannot read
the key can still copy, rename or delete runs, but cannot make one the server serves: a changed
file changes its hash, a changed hash changes the message, a renamed run changes the name.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from pathlib import Path
import stat
from typing import Any

from poem_ros.errors import ConfigError, RunError

__all__ = ['SCHEME', 'KEY_MIN_BYTES', 'read_key', 'run_message', 'sign_run', 'verify_run',
           'key_warning', 'serving_key']

SCHEME = 'hmac-sha256'
KEY_MIN_BYTES = 16
"""128 bits: the least an HMAC key should carry."""
KEY_MAX_BYTES = 4096


def read_key(path: str | Path, key_name: str) -> bytes:
    """
    Return the secret key in the file ``path`` (surrounding whitespace dropped).

    ConfigError naming ``key_name`` if it is not a regular file of 16 to 4096 bytes.
    """
    p = Path(path).expanduser()
    try:
        info = p.stat()
    except OSError as exc:
        raise ConfigError(f'{key_name} {p}: {exc.strerror or exc}') from None
    if not stat.S_ISREG(info.st_mode) or info.st_size > KEY_MAX_BYTES:
        raise ConfigError(f'{key_name} {p} must be a regular file of at most {KEY_MAX_BYTES}'
                          ' bytes')
    try:
        key = p.read_bytes().strip()
    except OSError as exc:
        raise ConfigError(f'{key_name} {p}: {exc.strerror or exc}') from None
    if len(key) < KEY_MIN_BYTES:
        raise ConfigError(
            f'{key_name} {p} holds {len(key)} bytes; a signing key needs at least'
            f' {KEY_MIN_BYTES} (e.g. `head -c 32 /dev/urandom | base64 > {p}`)'
        )
    return key


def key_warning(path: str | Path) -> str | None:
    """Return a warning when a key file can be read by others than its owner (None if not)."""
    mode = os.stat(Path(path).expanduser()).st_mode
    if mode & (stat.S_IRGRP | stat.S_IROTH):
        return (f'{path} is readable by group or others (mode {stat.filemode(mode)}): whoever'
                ' reads it can sign runs (chmod 600)')
    return None


def run_message(name: str, files: dict[str, str]) -> bytes:
    """Return what is signed: the run's name, its file hashes and its config hash, as JSON."""
    return json.dumps(
        {'run': name, 'files': dict(sorted(files.items())), 'config': files.get('config.yaml')},
        sort_keys=True, separators=(',', ':'),
    ).encode()


def sign_run(name: str, files: dict[str, str], key: bytes) -> dict[str, str]:
    """Return the ``signature`` entry of a run's summary.json."""
    if 'config.yaml' not in files:
        raise RunError(f'run {name} lists no config.yaml hash: nothing to sign it by')
    mac = hmac.new(key, run_message(name, files), hashlib.sha256).hexdigest()
    return {'scheme': SCHEME, 'value': mac}


def verify_run(summary: dict[str, Any], name: str, key: bytes) -> None:
    """Raise RunError unless ``summary`` carries a valid signature of run ``name`` by ``key``."""
    sig = summary.get('signature')
    if not isinstance(sig, dict) or sig.get('scheme') != SCHEME:
        raise RunError(f'run {name} is not signed (policy_server.trusted_key is set): refused')
    files = summary.get('files')
    expected = hmac.new(key, run_message(name, files), hashlib.sha256).hexdigest()
    if not isinstance(sig.get('value'), str) or not hmac.compare_digest(expected, sig['value']):
        raise RunError(
            f'run {name}: its signature does not verify with policy_server.trusted_key (changed,'
            ' renamed, or signed by another key): refused'
        )


def serving_key(trusted_key: str, actor_dir: Path) -> tuple[bytes | None, list[str]]:
    """
    Return policy_server.trusted_key's key (None: runs are not signed) and the warnings to log.

    ConfigError for a key inside ``actor_dir``, where whoever writes runs could read it.
    """
    if not trusted_key:
        return None, [
            'runs are not signed (policy_server.trusted_key empty): any run inside'
            f' {actor_dir} whose files match their summary.json hashes is served; whoever can'
            ' write there chooses the actor (set learner.signing_key and'
            ' policy_server.trusted_key to require signed runs)'
        ]
    path = Path(trusted_key).expanduser()
    if path.resolve().is_relative_to(actor_dir.resolve()):
        raise ConfigError(
            f'policy_server.trusted_key {path} lies inside policy_server.actor_dir'
            f' {actor_dir}: whoever writes runs could read it; keep it outside'
        )
    key = read_key(path, 'policy_server.trusted_key')
    loose = key_warning(path)
    return key, [loose] if loose else []
