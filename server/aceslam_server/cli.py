"""``aceslam-server``: serve, keys create / revoke, trust add.

Settings come from ``ACESLAM_*`` environment variables; ``--data-dir`` overrides
``ACESLAM_DATA_DIR``. Every command opens the storage the same way (``storage.open_storage``):
``ACESLAM_DATABASE_URL=postgresql://...`` points all of them at a shared PostgreSQL database.
Bad input, an unreachable database or a newer schema exits 2 with a one-line ``error:`` message.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .settings import SettingsError
from .storage.base import StorageError


def _settings(args: argparse.Namespace):
    from pydantic import ValidationError

    from .settings import Settings

    overrides = {"data_dir": args.data_dir} if getattr(args, "data_dir", None) else {}
    try:
        return Settings(**overrides)
    except ValidationError as e:
        first = e.errors()[0]
        name = "ACESLAM_" + "_".join(str(x) for x in first["loc"]).upper()
        raise SettingsError(f"invalid setting {name}: {first['msg']}") from None


def cmd_serve(args: argparse.Namespace) -> int:
    import torch
    import uvicorn

    from .app import create_app

    settings = _settings(args)
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    if args.engine == "ray":
        try:
            from .ray_engine import serve_forever
        except ImportError:
            return _fail("--engine ray needs Ray Serve: install the scale extra (scripts/install.sh dev,server,client,scale)")
        serve_forever(settings, args.host, args.port)
        return 0
    app = create_app(settings)
    # SQLite: one process owns the data dir; with ACESLAM_DATABASE_URL every node shares the database
    uvicorn.run(app, host=args.host, port=args.port, log_level=settings.log_level.lower(), access_log=args.access_log)
    return 0


def cmd_keys_create(args: argparse.Namespace) -> int:
    from .auth import create_key, parse_scopes
    from .storage import open_storage

    try:
        scopes = parse_scopes(args.scopes)
        storage = open_storage(_settings(args))
        try:
            key = create_key(storage, args.tenant, scopes)
        finally:
            storage.close()
    except ValueError as e:
        return _fail(str(e))
    print(key)
    print(f"# tenant {args.tenant!r}, scopes {','.join(sorted(scopes))}; shown once, stored hashed", file=sys.stderr)
    return 0


def cmd_keys_revoke(args: argparse.Namespace) -> int:
    from .storage import open_storage

    storage = open_storage(_settings(args))
    try:
        n = storage.revoke_key(args.key[:10])
    finally:
        storage.close()
    if not n:
        return _fail("no such key")
    print(f"revoked {n} key(s)")
    return 0


def cmd_trust_add(args: argparse.Namespace) -> int:
    from aceslam.errors import KeyFileError
    from aceslam.fileio import read_bounded

    from .storage import open_storage
    from .storage.base import MAX_PEM_BYTES

    try:
        pem = read_bounded(args.pub, MAX_PEM_BYTES, "public key", KeyFileError)
        storage = open_storage(_settings(args))
        try:
            kid = storage.add_trusted_key(pem)  # the file as given, byte for byte
            where = storage.trusted_location()
        finally:
            storage.close()
    except KeyFileError as e:
        return _fail(str(e) if str(e).startswith("public key") else f"{args.pub}: {e}")
    print(f"trusted signer {kid} ({where})")
    return 0


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="aceslam-server", description="ACE-SLAM relocalization server")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    data = argparse.ArgumentParser(add_help=False)
    data.add_argument(
        "--data-dir",
        type=Path,
        metavar="DIR",
        help="where keys, maps and trusted signers live (default: $ACESLAM_DATA_DIR, else ./aceslam-data)",
    )

    s = sub.add_parser(
        "serve",
        parents=[data],
        help="run the HTTP server",
        description="Run the HTTP server (other settings: ACESLAM_* environment variables, docs).",
    )
    s.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on; 0.0.0.0 listens on every interface (default: 127.0.0.1, this machine only)",
    )
    s.add_argument("--port", type=int, default=8000, help="TCP port to listen on (default: 8000)")
    s.add_argument("--access-log", action="store_true", help="log one line per request (paths only, never bodies)")
    s.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: this one process (default); ray: Ray Serve, localization in Localizer replicas "
        "(ACESLAM_RAY_* settings, docs/deploy.md; needs the scale extra)",
    )
    s.set_defaults(func=cmd_serve)

    keys = sub.add_parser("keys", help="API keys").add_subparsers(dest="keys_command", required=True, metavar="COMMAND")
    kc = keys.add_parser(
        "create",
        parents=[data],
        help="create an API key (printed once)",
        description="Create an API key for a tenant; the key is printed once on stdout and stored hashed.",
    )
    kc.add_argument("--tenant", required=True, help="the tenant the key acts for (maps are per tenant)")
    kc.add_argument("--scopes", required=True, help="comma-separated: maps:write,maps:read,localize,sessions")
    kc.set_defaults(func=cmd_keys_create)
    kr = keys.add_parser("revoke", parents=[data], help="revoke an API key")
    kr.add_argument("key", help="the key, or its first 10 characters")
    kr.set_defaults(func=cmd_keys_revoke)

    trust = sub.add_parser("trust", help="trusted map signers").add_subparsers(
        dest="trust_command", required=True, metavar="COMMAND"
    )
    ta = trust.add_parser(
        "add",
        parents=[data],
        help="trust a signer's public key (.pub)",
        description="Trust a signer: the server accepts uploaded maps signed with this key.",
    )
    ta.add_argument("pub", type=Path, help="the signer's Ed25519 public key (.pub, PEM)")
    ta.set_defaults(func=cmd_trust_add)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (SettingsError, StorageError) as e:
        return _fail(str(e))
    except OSError as e:
        return _fail(str(e))


if __name__ == "__main__":
    sys.exit(main())
