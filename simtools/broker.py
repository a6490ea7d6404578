"""A real mosquitto broker for the tests and the demo, configured as the one that ships.

:class:`Mosquitto` runs ``mosquitto`` in its own process on a free port of
127.0.0.1. Its configuration is the repository's own conf.d file,
``systemd/mosquitto/companion.conf``, rendered with the listener, the paths
under ``/etc/mosquitto`` and the persistence folder moved into ``workdir``,
and included from a main file laid out as Debian's ``mosquitto.conf`` is
(persistence folder, log file, ``include_dir``): the tests exercise the TLS
settings, the packet limit and the ACL (``systemd/mosquitto/acl``) that an
installation gets. Certificates are made on the spot with trustme (a CA and a
server certificate for 127.0.0.1 and localhost); passwords are hashed with
``mosquitto_passwd -b``.

Without ``users`` the broker is the plain one of the demo: anonymous clients,
no ACL, still the shipped ``max_packet_size``.

Files in ``workdir``: ``mosquitto.conf`` (main), ``conf.d/companion.conf``
(rendered), ``acl``, ``passwd``, ``ca.pem``, ``server.pem``, ``server.key``,
``data/`` (persistence), ``mosquitto.log`` (the broker's log) and
``stderr.log``.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
import socket
import ssl
import subprocess
import time
import weakref
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType

from companion.errors import CompanionError, ConfigError

ROOT = Path(__file__).resolve().parent.parent
REPO_CONF = ROOT / "systemd" / "mosquitto" / "companion.conf"
REPO_ACL = ROOT / "systemd" / "mosquitto" / "acl"
HOST = "127.0.0.1"
#: Operator user names are the vehicle id with this suffix (see the ACL).
OPERATOR_SUFFIX = "-gcs"

_SETUP_HINT = "run scripts/setup.sh (it installs mosquitto and mosquitto-clients with apt)"


class BrokerError(CompanionError):
    """The test broker could not be set up or started. ``reason`` says why (with
    the tail of mosquitto's own output where it ran)."""

    def __init__(self, reason: str) -> None:
        super().__init__(f"mosquitto: {reason}")
        self.reason = reason


def _find(name: str) -> Path:
    found = shutil.which(name)
    if found is not None:
        return Path(found)
    # Debian puts the broker in /usr/sbin, which a normal user's PATH lacks.
    for folder in ("/usr/sbin", "/usr/local/sbin", "/usr/bin"):
        candidate = Path(folder) / name
        if os.access(candidate, os.X_OK):
            return candidate
    raise BrokerError(f"{name} not found on PATH nor in /usr/sbin: {_SETUP_HINT}")


def find_mosquitto() -> Path:
    """The ``mosquitto`` executable; :class:`BrokerError` naming setup.sh if missing."""
    return _find("mosquitto")


def find_mosquitto_passwd() -> Path:
    """The ``mosquitto_passwd`` executable; :class:`BrokerError` naming setup.sh if missing."""
    return _find("mosquitto_passwd")


def render_acl(vehicle_ids: Iterable[str], acl_text: str | None = None) -> str:
    """The shipped ACL with one operator block per vehicle in ``vehicle_ids``.

    Everything before the first ``user`` line (the per-vehicle ``pattern``
    lines) is kept as it is; the first ``user <id>-gcs`` block is the template,
    repeated with its vehicle id replaced. ``acl_text`` None reads
    ``systemd/mosquitto/acl``. This is how a vehicle is added (README).
    """
    text = REPO_ACL.read_text() if acl_text is None else acl_text
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.split()[:1] == ["user"]]
    if not starts:
        raise ConfigError("acl", "has no 'user <id>-gcs' block to use as the operator template")
    first = starts[0]
    end = starts[1] if len(starts) > 1 else len(lines)
    block = [line for line in lines[first:end] if line.strip() and not line.startswith("#")]
    user = block[0].split(maxsplit=1)[1].strip()
    if not user.endswith(OPERATOR_SUFFIX):
        raise ConfigError("acl", f"first user block is {user!r}, not '<id>{OPERATOR_SUFFIX}'")
    template_id = user.removesuffix(OPERATOR_SUFFIX)
    out = lines[:first]
    for vehicle_id in vehicle_ids:
        _check_vehicle_id(vehicle_id)
        # Whole names only: the user name, and the id level of the topics.
        out += [
            b.replace(template_id + OPERATOR_SUFFIX, vehicle_id + OPERATOR_SUFFIX).replace(
                f"/{template_id}/", f"/{vehicle_id}/"
            )
            for b in block
        ]
        out.append("")
    return "\n".join(out) + "\n"


def _check_vehicle_id(vehicle_id: str) -> None:
    if not vehicle_id or any(c in vehicle_id for c in "/+# :\t\n"):
        raise ConfigError(
            "vehicle_id", f"{vehicle_id!r} is empty or has '/', '+', '#', ':' or space"
        )
    if vehicle_id.endswith(OPERATOR_SUFFIX):
        raise ConfigError(
            "vehicle_id", f"{vehicle_id!r} ends in {OPERATOR_SUFFIX!r} (an operator's name)"
        )


def render_config(
    conf_text: str,
    *,
    port: int,
    tls_files: tuple[Path, Path, Path] | None,
    password_file: Path | None,
    acl_file: Path | None,
) -> str:
    """``companion.conf`` with its listener on ``HOST:port`` and its paths replaced.

    ``tls_files`` is (CA, server certificate chain, server key), None for a
    plain listener (the TLS lines are dropped). ``password_file`` None allows
    anonymous clients; ``acl_file`` None drops the ACL. Every other line
    (persistence, ``max_packet_size``, ...) is kept as it ships. The shipped
    file must have each directive replaced here, so that a change to it cannot
    leave the tests on settings of their own.
    """
    replace: dict[str, str | None] = {
        "listener": f"{port} {HOST}",
        "cafile": str(tls_files[0]) if tls_files else None,
        "certfile": str(tls_files[1]) if tls_files else None,
        "keyfile": str(tls_files[2]) if tls_files else None,
        "tls_version": "" if tls_files else None,  # "": keep the shipped value
        "allow_anonymous": "false" if password_file else "true",
        "password_file": str(password_file) if password_file else None,
        "acl_file": str(acl_file) if acl_file else None,
    }
    seen: dict[str, int] = {}
    out: list[str] = ["# Rendered by simtools/broker.py from systemd/mosquitto/companion.conf."]
    for line in conf_text.splitlines():
        words = line.split(maxsplit=1)
        key = words[0] if words and not words[0].startswith("#") else None
        if key is None or key not in replace:
            out.append(line)
            continue
        seen[key] = seen.get(key, 0) + 1
        value = replace[key]
        if value is None:
            continue
        out.append(line if value == "" else f"{key} {value}")
    missing = sorted(k for k in replace if k not in seen and k != "tls_version")
    if missing:
        raise ConfigError(
            "companion.conf", f"has no {', '.join(missing)} line (what the tests replace)"
        )
    if seen["listener"] != 1:
        raise ConfigError(
            "companion.conf", f"has {seen['listener']} listeners; the runner renders one"
        )
    return "\n".join(out) + "\n"


def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        port: int = s.getsockname()[1]
        return port


def _tail(path: Path, start: int = 0, chars: int = 3000) -> str:
    try:
        with path.open("rb") as f:
            f.seek(start)
            return f.read().decode(errors="replace")[-chars:]
    except OSError:
        return ""


SERVICE_MANAGER_VARIABLES = ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID")


def child_environment() -> dict[str, str]:
    """This process's environment less systemd's notify variables: a helper process
    (the broker, the mock vehicle) must never notify on the companion's behalf."""
    return {k: v for k, v in os.environ.items() if k not in SERVICE_MANAGER_VARIABLES}


def _reap(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


class Mosquitto:
    """A real mosquitto process on 127.0.0.1; a sync and an async context manager.

    Args:
        workdir: where its configuration, certificates, password file,
            persistence and logs go (created; no whitespace in the path, which
            mosquitto's configuration cannot quote).
        port: TCP port; None picks a free one (kept across restarts).
        tls: a TLS listener (``mqtts://``) with a fresh trustme CA; clients
            trust :attr:`ca_path` (or use :meth:`client_tls_context`).
        users: user name → password. None: anonymous clients allowed and no
            ACL (the plain demo and test broker). Given: only these users, and
            ``acl`` applies.
        acl: a mosquitto ACL file. None: the repository's
            ``systemd/mosquitto/acl`` when ``users`` are given, no ACL
            otherwise (see :func:`render_acl` for other vehicle ids).

    Entering starts it; leaving stops it cleanly (:meth:`stop`). :meth:`kill`
    is SIGKILL, as a broker that dies mid-flight; :meth:`start` again brings
    it back on the same port (retained messages survive a clean stop, which
    saves the persistence file; a kill loses what was not saved).
    """

    start_timeout_s = 10.0
    stop_timeout_s = 5.0

    def __init__(
        self,
        workdir: Path,
        *,
        port: int | None = None,
        tls: bool = False,
        users: Mapping[str, str] | None = None,
        acl: Path | None = None,
    ) -> None:
        if any(c.isspace() for c in str(workdir)):
            raise ConfigError("workdir", f"{workdir} has whitespace, which mosquitto cannot read")
        for name, password in (users or {}).items():
            if not name or any(c in name for c in ": \t\n"):
                raise ConfigError("users", f"user name {name!r} is empty or has ':' or space")
            if not password:
                raise ConfigError("users", f"user {name!r} has an empty password")
        self.workdir = workdir.resolve()
        self.tls = tls
        self.users: dict[str, str] | None = dict(users) if users is not None else None
        self.acl: Path | None = acl if acl is not None or users is None else REPO_ACL
        self._port = port
        self._port_given = port is not None
        self._proc: subprocess.Popen[bytes] | None = None
        self._prepared = False
        self._ever_started = False
        self._reaper: weakref.finalize[[subprocess.Popen[bytes]], Mosquitto] | None = None

    # ---- addresses -------------------------------------------------------------

    @property
    def host(self) -> str:
        return HOST

    @property
    def port(self) -> int:
        if self._port is None:
            self._port = _free_tcp_port()
        return self._port

    @property
    def url(self) -> str:
        """``mqtt://127.0.0.1:PORT``, or ``mqtts://`` with TLS."""
        return f"{'mqtts' if self.tls else 'mqtt'}://{HOST}:{self.port}"

    @property
    def ca_path(self) -> Path | None:
        """The CA (PEM) clients must trust; None without TLS."""
        return self.workdir / "ca.pem" if self.tls else None

    @property
    def log_path(self) -> Path:
        """The broker's own log (connections, refusals, disconnect reasons)."""
        return self.workdir / "mosquitto.log"

    def client_tls_context(self) -> ssl.SSLContext | None:
        """A client context that trusts only :attr:`ca_path`; None without TLS."""
        if self.ca_path is None:
            return None
        return ssl.create_default_context(cafile=str(self.ca_path))

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # ---- set-up ----------------------------------------------------------------

    def _prepare(self) -> None:
        work = self.workdir
        (work / "conf.d").mkdir(parents=True, exist_ok=True)
        (work / "data").mkdir(exist_ok=True)
        tls_files: tuple[Path, Path, Path] | None = None
        if self.tls:
            import trustme  # a dev dependency: only TLS brokers (tests) need it

            ca = trustme.CA()
            server = ca.issue_cert(HOST, "localhost")
            tls_files = (work / "ca.pem", work / "server.pem", work / "server.key")
            ca.cert_pem.write_to_path(str(tls_files[0]))
            with tls_files[1].open("wb") as f:  # the chain: leaf first
                for pem in server.cert_chain_pems:
                    f.write(pem.bytes())
            server.private_key_pem.write_to_path(str(tls_files[2]))
            tls_files[2].chmod(0o600)
        password_file: Path | None = None
        if self.users is not None:
            password_file = work / "passwd"
            password_file.write_text("")
            password_file.chmod(0o600)
            tool = str(find_mosquitto_passwd())
            for name, password in self.users.items():
                done = subprocess.run(
                    [tool, "-b", str(password_file), name, password],
                    capture_output=True,
                    text=True,
                    timeout=10,
                    check=False,
                )
                if done.returncode != 0:
                    raise BrokerError(
                        f"mosquitto_passwd for {name!r}: {done.stderr or done.stdout}"
                    )
        acl_file: Path | None = None
        if self.acl is not None:
            acl_file = work / "acl"
            acl_file.write_text(self.acl.read_text())
            acl_file.chmod(0o600)
        self._write_conf(tls_files, password_file, acl_file)
        self._prepared = True

    def _write_conf(
        self,
        tls_files: tuple[Path, Path, Path] | None,
        password_file: Path | None,
        acl_file: Path | None,
    ) -> None:
        work = self.workdir
        (work / "conf.d" / "companion.conf").write_text(
            render_config(
                REPO_CONF.read_text(),
                port=self.port,
                tls_files=tls_files,
                password_file=password_file,
                acl_file=acl_file,
            )
        )
        main = [
            "# Written by simtools/broker.py, laid out as Debian's /etc/mosquitto/mosquitto.conf.",
            f"persistence_location {work / 'data'}/",
            f"log_dest file {self.log_path}",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "log_type information",
            "log_type subscribe",
            f"include_dir {work / 'conf.d'}",
        ]
        if os.geteuid() == 0:
            # As root, mosquitto drops to the "mosquitto" user, which cannot write here.
            main.insert(1, "user root")
        (work / "mosquitto.conf").write_text("\n".join(main) + "\n")

    # ---- life cycle --------------------------------------------------------------

    def start(self) -> None:
        """Start the broker (again, on the same port) and wait until it accepts
        TCP connections; :class:`BrokerError` with its log on failure or after
        :attr:`start_timeout_s`."""
        if self.running:
            return
        mosquitto = find_mosquitto()
        if not self._prepared:
            self._prepare()
        for attempt in range(3):
            try:
                self._start_once(mosquitto)
                self._ever_started = True
                return
            except BrokerError as exc:
                # A port picked free can be taken before mosquitto binds it.
                if (
                    self._port_given
                    or self._ever_started
                    or "in use" not in exc.reason
                    or attempt == 2
                ):
                    raise
                self._port = _free_tcp_port()
                self._prepared = False
                self._prepare()
        raise AssertionError("unreachable")

    def _start_once(self, mosquitto: Path) -> None:
        log_start = self.log_path.stat().st_size if self.log_path.exists() else 0
        stderr_path = self.workdir / "stderr.log"
        with stderr_path.open("ab") as stderr:
            err_start = stderr.tell()
            proc = subprocess.Popen(
                [str(mosquitto), "-c", str(self.workdir / "mosquitto.conf")],
                stdin=subprocess.DEVNULL,
                stdout=stderr,
                stderr=stderr,
                env=child_environment(),
                start_new_session=True,  # a Ctrl-C to the tests does not reach it first
            )
        self._proc = proc
        # A test process that ends without stop() must not leave a broker behind.
        self._reaper = weakref.finalize(self, _reap, proc)
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                self._forget()
                output = _tail(stderr_path, err_start) + _tail(self.log_path, log_start)
                raise BrokerError(f"exited with {proc.returncode} at start: {output.strip()}")
            # Ready: its own log says so (not some other process on a reused port)
            # and the port takes a connection.
            if " running" in _tail(self.log_path, log_start) and self._accepts():
                return
            time.sleep(0.02)
        self.kill()
        output = _tail(stderr_path, err_start) + _tail(self.log_path, log_start)
        raise BrokerError(
            f"not accepting on {HOST}:{self.port} within {self.start_timeout_s} s: {output}"
        )

    def _accepts(self) -> bool:
        try:
            with socket.create_connection((HOST, self.port), timeout=0.5) as sock:
                context = self.client_tls_context()
                if context is not None:
                    # A full handshake: the listener is up with its certificate (a
                    # bare TCP probe would be logged as a failed TLS connection).
                    with context.wrap_socket(sock, server_hostname=HOST):
                        pass
                return True
        except (OSError, ssl.SSLError):
            return False

    def stop(self) -> None:
        """Stop cleanly (SIGTERM: mosquitto saves its persistence file); SIGKILL
        after :attr:`stop_timeout_s`. Nothing to do when not running."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._forget()

    def kill(self) -> None:
        """SIGKILL, as a broker that dies mid-flight: clients see the TCP
        connection drop, no DISCONNECT, nothing saved."""
        proc = self._proc
        if proc is None:
            return
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        self._forget()

    def _forget(self) -> None:
        self._proc = None
        if self._reaper is not None:
            self._reaper.detach()
            self._reaper = None

    def log_text(self) -> str:
        """The broker's log so far."""
        return _tail(self.log_path, chars=1_000_000)

    def __enter__(self) -> Mosquitto:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    async def __aenter__(self) -> Mosquitto:
        await asyncio.to_thread(self.start)
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        stopping = asyncio.create_task(asyncio.to_thread(self.stop), name="mosquitto-stop")
        try:
            await asyncio.shield(stopping)
        except asyncio.CancelledError:
            # A cancelled test must not leave the broker running: finish, then re-raise.
            await stopping
            raise


__all__ = [
    "OPERATOR_SUFFIX",
    "REPO_ACL",
    "REPO_CONF",
    "BrokerError",
    "Mosquitto",
    "child_environment",
    "find_mosquitto",
    "find_mosquitto_passwd",
    "render_acl",
    "render_config",
]
