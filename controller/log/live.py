"""The live viewer: where a run streams while its file is written (connect, spawn or serve)."""

from __future__ import annotations

import os
import socket
import sys
from dataclasses import dataclass
from urllib.parse import quote, urlsplit

import rerun as rr

from ciddp.controller.log.layout import LogError

WEB_VIEWER_PORT = 9090      # where --serve's web viewer listens by default (rerun's default), at --url's host


@dataclass(frozen=True)
class LiveViewer:
    """Where a run streams while it is written, with rerun's flag names.

    mode "connect": to a viewer already listening at `url`; "spawn": start the
    native viewer listening at `url`'s port, then stream to it; "serve": host a
    gRPC server at `url` (bound to its host) and a web viewer connected to it,
    on `web_port` at the same host.
    `url` is a rerun gRPC URL, rerun+http://HOST:PORT/proxy.
    """

    mode: str
    url: str
    web_port: int = WEB_VIEWER_PORT

    MODES = ("connect", "spawn", "serve")

    def __post_init__(self):
        if self.mode not in self.MODES:
            raise ValueError(f"LiveViewer mode {self.mode!r}: expected one of {self.MODES}")
        self.address()  # a bad URL fails here, before any work
        if not 0 < self.web_port < 65536:
            raise LogError(f"--web-port {self.web_port}: expected a port in [1, 65535]")

    def address(self) -> tuple[str, int]:
        """(host, port) of the URL; LogError if it is not rerun+http(s)://HOST:PORT/proxy or rerun://..."""
        parts = urlsplit(self.url)
        if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or parts.path != "/proxy" \
                or not parts.hostname:
            raise LogError(f"--url {self.url}: expected rerun+http://HOST:PORT/proxy")
        try:
            port = parts.port or 9876
        except ValueError:
            raise LogError(f"--url {self.url}: the port is not a number in [0, 65535]") from None
        return parts.hostname, port

    def check_ready(self) -> None:
        """LogError (one line, before any work) when this way of watching cannot work here."""
        host, port = self.address()
        if self.mode == "connect":
            try:
                socket.create_connection((host, port), timeout=2.0).close()
            except OSError as e:
                raise LogError(f"--connect: no viewer listening at {self.url} ({e.strerror or e}); "
                               f"start one with `rerun`, or use --spawn") from None
        elif self.mode == "spawn" and sys.platform.startswith("linux") and not (
                os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            # The native viewer would fail to open a window (after seconds of its own errors).
            raise LogError("--spawn: no display to open the viewer on (DISPLAY and WAYLAND_DISPLAY unset); "
                           "use --serve and a browser, or --connect to a viewer elsewhere")
        elif self.mode == "serve":  # rerun only logs a failed listen, and the run would serve nothing
            try:
                with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
                    probe.bind((host, port))
            except OSError as e:
                raise LogError(f"--serve: cannot listen at {self.url} ({e.strerror or e}); "
                               f"choose another address or port with --url") from None
            try:  # the web viewer rerun serves beside the data, at the same host
                with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
                    probe.bind((host, self.web_port))
            except OSError as e:
                raise LogError(f"--serve: the web viewer's port {self.web_port} is in use ({e.strerror or e}): "
                               f"another run is serving; wait for it, choose another with --web-port, "
                               f"or watch this one with --connect") from None

    def sink(self, rec: rr.RecordingStream):
        """The rerun sink streaming to this viewer (spawning the viewer first if asked)."""
        host, port = self.address()
        if self.mode == "serve":
            return _relay_server_sink(bind_ip=host, port=port)
        if self.mode == "spawn":
            # Starts `rerun` (the viewer), or reuses the one already listening on the port.
            rr.spawn(port=port, connect=False, recording=rec)
        return rr.GrpcSink(self.url)

    def browser_link(self) -> str:
        """For "serve": the web viewer's page that opens this run. The plain page is rerun's welcome
        screen; its `url` query names the data source to open (rerun's own links are made so)."""
        host, _ = self.address()
        shown = f"[{host}]" if ":" in host else host  # an IPv6 address, bracketed as URLs need
        return f"http://{shown}:{self.web_port}/?url={quote(self.url, safe='')}"

    def after_start(self) -> None:
        """What follows the first data: for "serve", the web viewer, connected to our server."""
        if self.mode == "serve":
            host, _ = self.address()
            try:
                rr.serve_web_viewer(bind_ip=host, web_port=self.web_port, open_browser=True, connect_to=self.url)
            except RuntimeError as e:  # taken since check_ready
                raise LogError(f"--serve: cannot serve the web viewer on port {self.web_port} "
                               f"({str(e).splitlines()[0]})") from None


def _relay_server_sink(**address) -> rr.RelayServerSink:
    """rerun's in-process gRPC server: RelayServerSink from rerun-sdk 0.47 on (GrpcServerSink, its old
    name, is deprecated there), GrpcServerSink before it."""
    sink = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink
    return sink(**address)
