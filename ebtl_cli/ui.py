"""`ebtl ui`: serve a read-only web view of a results database on this machine (Flask, `ebtl[ui]`)."""
from __future__ import annotations

import ipaddress
import socket
import sys
from pathlib import Path
from typing import List, Optional

import typer

from ebtl_cli.common import DbOption, UserError, db_location, err_console, read_store, user_errors

INSTALL_HINT = ("pip install 'ebtl[ui]' (a checkout: .venv/bin/pip install -c constraints.txt -e '.[ui]')")
DEFAULT_PORT = 8765


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def ui(
    db: Optional[str] = DbOption,
    port: int = typer.Option(DEFAULT_PORT, "--port", "-p", min=0, max=65535, help="TCP port (0: any free one, printed)"),
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on; the default keeps it on this machine"),
    reports: Optional[List[Path]] = typer.Option(None, "--reports", help="a report folder to link (`ebtl report paper ... --out DIR`); repeatable"),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="log every request on stderr"),
):
    """Browse the runs of a results database in a web browser: filters and sorting, a page per run
    (status, provenance, evaluation and guidance charts, checkpoints, energy scores, the resolved
    recipe), links to study reports. Read-only: the database is never written. Ctrl-C stops it."""
    with user_errors():
        try:
            _serve(db, port, host, reports or [], verbose)
        except KeyboardInterrupt:   # Ctrl-C before the server took over (it stops quietly on its own)
            pass
        typer.echo("ebtl ui: stopped")


def _serve(db: Optional[str], port: int, host: str, reports: List[Path], verbose: bool) -> None:
    """Open the database read-only, bind the socket, serve until Ctrl-C (werkzeug returns then)."""
    try:
        import flask  # noqa: F401
        from werkzeug.serving import make_server
    except ImportError:
        raise UserError(f"ebtl ui needs Flask, which is not installed: {INSTALL_HINT}") from None
    folders = []
    for folder in reports:
        if not folder.is_dir():
            raise UserError(f"--reports {folder}: no such folder (make one with `ebtl report paper STUDY.yaml --out {folder}`)")
        folders.append(folder)
    from ebtl_cli.web.app import create_app
    store = read_store(db)
    label = db_location(store)
    app = create_app(store, db_label=label, reports=folders, db_arg=db)
    import logging
    logging.getLogger("werkzeug").setLevel(logging.INFO if verbose else logging.WARNING)
    # the socket is bound here, so a port in use is one error line (werkzeug would print and exit)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
    except OSError as exc:
        sock.close()
        store.close()
        reason = exc.strerror or str(exc) or type(exc).__name__
        raise UserError(f"cannot listen on {host}:{port}: {reason}; pass another --port (0: any free one)") from None
    bound = sock.getsockname()[1]
    server = make_server(host, bound, app, threaded=True, fd=sock.fileno())
    sock.close()   # the server holds its own duplicate
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{bound}/"
    if not _loopback(host):
        err_console.print(f"warning: listening on {host}: anyone who can reach this machine can read the database",
                          highlight=False, soft_wrap=True)
    typer.echo(f"ebtl ui: {label} (read-only) at {url}  (Ctrl-C stops)")
    sys.stdout.flush()
    try:
        server.serve_forever()
    finally:
        server.server_close()
        store.close()
