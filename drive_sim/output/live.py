"""Live viewing, the way Rerun's own examples offer it (spawn a viewer, connect to one,
serve the web viewer): the drive streams to a viewer while it runs.

In every live mode the recording is still written to ``NAME.rrd`` (through the same
``NAME.partial.rrd`` discipline as a plain run): the stream is teed to a file sink
and a gRPC sink (``RecordingStream.set_sinks``), with the same default blueprint.

- ``spawn``: starts the desktop viewer of this environment (``rr.spawn``; the viewer
  outlives the run, as in Rerun's examples) and streams to it;
- ``connect``: streams to a viewer or server that is already running at ``url``;
- ``serve_web``: starts Rerun's web viewer with its gRPC proxy on 127.0.0.1
  (``rerun --serve-web --bind 127.0.0.1``, its own process group), streams to it,
  and after the drive keeps serving until Ctrl-C (``session()``).

``where`` is the line that says where to look, printed before the first frame. A port
that is taken, a viewer that is not there, no display: one line before the drive
(``check_usable``: an ``ArgumentError`` naming the mode and the field, ``serve_web``,
``grpc_port``; the command layer names its options for them). However the run ends (a
signal included, ``drive_sim.run.interrupt``), ``session()`` stops the server it
started, and both ports are free again; the desktop viewer of ``spawn`` is the user's
window and stays open, as after a finished drive.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import urllib.parse
from contextlib import contextmanager
from dataclasses import dataclass

DEFAULT_GRPC_PORT = 9876  # Rerun's default viewer port
DEFAULT_WEB_PORT = 9090  # Rerun's default web-viewer port
MODES = ("spawn", "connect", "serve_web")


def grpc_url(port: int) -> str:
    return f"rerun+http://127.0.0.1:{port}/proxy"


@dataclass(frozen=True)
class Live:
    """Where a drive streams besides its file.

    mode : "spawn" | "connect" | "serve_web"
    url : connect: the gRPC URL of the running viewer (``rerun+http://HOST:PORT/proxy``)
    grpc_port : spawn / serve_web: the viewer's (proxy's) gRPC port on 127.0.0.1
    web_port : serve_web: the port of the web viewer's page on 127.0.0.1
    """

    mode: str
    url: str | None = None
    grpc_port: int = DEFAULT_GRPC_PORT
    web_port: int = DEFAULT_WEB_PORT

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown live mode {self.mode!r} (have {', '.join(MODES)})")

    @property
    def target(self) -> str:
        """The gRPC URL the drive streams to."""
        return self.url if self.mode == "connect" and self.url else grpc_url(self.grpc_port)

    @property
    def where(self) -> str:
        """Where to watch the drive, one line."""
        if self.mode == "serve_web":
            return f"serving the drive at {self.page_url}  (open it in a browser)"
        if self.mode == "spawn":
            return f"streaming the drive to the desktop viewer at {self.target}  (started unless one runs there)"
        return f"streaming the drive to the viewer at {self.target}"

    @property
    def page_url(self) -> str | None:
        """serve_web: the address to open in a browser."""
        if self.mode != "serve_web":
            return None
        from drive_sim.output.rerun_server import viewer_url

        return viewer_url(self.web_port, self.grpc_port)

    def check_usable(self) -> None:
        """Raise ArgumentError (one line, naming the mode and the fields: ``serve_web``,
        ``grpc_port``) where this mode cannot work here, before the drive."""
        from drive_sim.errors import ArgumentError

        no_display = sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        if self.mode == "spawn" and no_display:
            raise ArgumentError("spawn", "no display here (DISPLAY / WAYLAND_DISPLAY unset); use {serve_web} and open the "
                                         "printed address")
        if self.mode == "serve_web":
            if self.web_port == self.grpc_port:
                raise ArgumentError("serve_web", f"{{grpc_port}} and {{web_port}} are both {self.grpc_port}; give two ports")
            for port, field in ((self.web_port, "web_port"), (self.grpc_port, "grpc_port")):
                if not _port_free(port):
                    raise ArgumentError("serve_web", f"port {port} on 127.0.0.1 is in use (another viewer?); "
                                                     f"choose another with {{{field}}} PORT")
        if self.mode == "connect":
            url = urllib.parse.urlparse(self.target)
            if url.scheme not in ("rerun", "rerun+http", "rerun+https") or not url.hostname:
                raise ArgumentError("connect", f"{self.target!r} is not a Rerun gRPC URL (rerun+http://HOST:PORT/proxy)")
            try:  # a viewer that is not there would cost a timeout and a traceback after the drive
                socket.create_connection((url.hostname, url.port or DEFAULT_GRPC_PORT), timeout=5).close()
            except OSError as exc:
                raise ArgumentError("connect", f"no viewer at {self.target} ({exc.strerror or exc}); start one with "
                                               "`rerun`") from None

    @contextmanager
    def session(self):
        """The viewer side of the mode for the length of a run: serve_web starts the web
        viewer and its proxy here and stops them (process group) at the end."""
        if self.mode != "serve_web":
            yield self
            return
        from drive_sim.output.rerun_server import rerun_cli, stop_group, wait_port

        proc = subprocess.Popen(
            [rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(self.web_port),
             "--port", str(self.grpc_port)],
            env={**os.environ, "RERUN_ANALYTICS": "0"},
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        )
        try:
            wait_port(self.grpc_port, 30)
            wait_port(self.web_port, 30)
            yield self
        finally:
            stop_group(proc.pid)
            proc.wait(timeout=10)

    def attach(self, rec, partial_path, default_blueprint) -> None:
        """Make ``rec`` write ``partial_path`` and stream to this mode's viewer, both
        with ``default_blueprint``."""
        import rerun as rr

        if self.mode == "spawn":
            from drive_sim.output.rerun_server import rerun_cli

            rr.spawn(port=self.grpc_port, connect=False, hide_welcome_screen=True,
                     executable_path=rerun_cli(), recording=rec)
        rec.set_sinks(rr.FileSink(partial_path), rr.GrpcSink(self.target), default_blueprint=default_blueprint)


def _port_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:port (a server could bind it now; a closed
    connection's TIME_WAIT does not count, as for the servers, which reuse addresses)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True
