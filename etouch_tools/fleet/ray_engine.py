"""The Ray engine: a pool of actors (one model load each), one file at a time per actor.

Connecting never hangs: `ray.init` runs against a deadline (an HTTP server or a raylet on the
`--address` port otherwise keeps it retrying for minutes) and a failure is one line. Ray's own
log lines (its C++ core writes them to file descriptor 2) go to a log file that the start line or
the error names, not to the console. An actor whose process dies is restarted by Ray
(`max_restarts=-1`); the run gives its file to a worker again (`run._Scheduler`, up to
`work.MAX_ATTEMPTS`), and the retry first removes the killed attempt's temp file.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from etouch_tools.classify.core import ClassifyOptions
from etouch_tools.errors import EtouchError, InvalidDataError
from etouch_tools.fleet.work import WorkerLost, probe_writable, process_file
from etouch_tools.tables.writers import FLEET_EXTRA_HINT
from etouch_tools.threads import one_thread

if TYPE_CHECKING:
    from etouch_tools.snn.model import SNNModel

CONNECT_TIMEOUT_S = 60.0  # joining a cluster whose GCS answered the probe: only a safety net against a hang
LOCAL_START_TIMEOUT_S = 120.0  # starting a local instance on a busy machine
PROBE_TIMEOUT_S = 5.0  # the one gRPC call asking a GCS before ray.init


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise EtouchError(f"--engine ray needs Ray, which is not installed: {FLEET_EXTRA_HINT}") from None
    return ray


class FileWorker:
    """One Ray actor: loads the model once, then classifies the files it is given."""

    def __init__(self, options: ClassifyOptions, decisions: str | None) -> None:
        one_thread()
        self.options = options
        self.decisions = None if decisions is None else Path(decisions)
        self.model: SNNModel | None = None

    def _load(self, model_ref: list[Any]) -> None:
        """Once per actor process, at its first file. The ref comes wrapped in a list so Ray does
        not make it a constructor argument (which a restarted actor could lose)."""
        import ray

        from etouch_tools.snn import load_model

        model_files: dict[str, bytes] | None = ray.get(model_ref[0])
        if model_files is None:
            self.model = load_model(None)
            return
        with tempfile.TemporaryDirectory(prefix="etouch-model-") as d:  # workers need no copy of the model dir
            for name, data in model_files.items():
                (Path(d) / name).write_bytes(data)
            self.model = load_model(Path(d))

    def probe(self, dirs: list[str]) -> str | None:
        return probe_writable(dirs)

    def ping(self) -> None:
        """Called with retries through a restart: returns once the actor's new process is up."""

    def run(self, model_ref: list[Any], src: str, dst: str) -> tuple[Any, Any]:
        if self.model is None:
            self._load(model_ref)
        return process_file(Path(src), Path(dst), self.model, self.options, decisions=self.decisions)


def _model_files(model_dir: Path | None) -> dict[str, bytes] | None:
    if model_dir is None:
        return None
    return {p.name: p.read_bytes() for p in Path(model_dir).iterdir() if p.is_file() and p.suffix in (".json", ".safetensors")}


def _check_address(address: str) -> None:
    """A Ray head's GCS answers at HOST:PORT, asked one gRPC call with a short timeout; else one line
    saying what answers there instead (nothing, something that is not gRPC, another Ray port, a
    cluster that refuses this client's token). `auto` and `ray://` (Ray Client) are left to
    `ray.init`'s deadline."""
    if address == "auto" or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise InvalidDataError(f"--address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    import grpc
    from ray.core.generated import gcs_service_pb2, gcs_service_pb2_grpc

    token = _auth_token()
    with grpc.insecure_channel(address) as channel:
        try:
            gcs_service_pb2_grpc.NodeInfoGcsServiceStub(channel).GetClusterId(
                gcs_service_pb2.GetClusterIdRequest(), timeout=PROBE_TIMEOUT_S,
                metadata=[("authorization", f"Bearer {token}")] if token else [])
            return
        except grpc.RpcError as exc:
            code, details = exc.code(), (exc.details() or "").strip()
    if code == grpc.StatusCode.UNIMPLEMENTED:
        why = ("a gRPC server answers there but it is not a Ray head's GCS (a raylet or another Ray port?); "
               "give the head's --port of `ray start --head` (6379 by default)")
    elif code == grpc.StatusCode.UNAUTHENTICATED:
        why = ("the Ray cluster there refused this client's token; copy the head's ~/.ray/auth_token here "
               "(or point RAY_AUTH_TOKEN_PATH at it, see docs/fleet.md)")
    elif code == grpc.StatusCode.DEADLINE_EXCEEDED:
        why = f"nothing answered within {PROBE_TIMEOUT_S:g} s"
    elif code == grpc.StatusCode.UNAVAILABLE and "HTTP/2" not in details:
        why = f"cannot reach a Ray cluster there ({_last_reason(details) or code.name})"
    else:  # a server that does not speak gRPC (HTTP/1, ...) or another gRPC failure
        why = f"something that is not a Ray cluster answers there ({_last_reason(details) or code.name})"
    raise InvalidDataError(f"--address {address}: {why}")


def _last_reason(details: str) -> str:
    """gRPC's innermost reason: "... ipv4:127.0.0.1:1: Failed to connect to remote host: Connection refused" -> the last part."""
    return details.rpartition(": ")[2].strip(" ]")


def _auth_token() -> str | None:
    """The token Ray would send, in Ray's order: RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH, ~/.ray/auth_token."""
    if os.environ.get("RAY_AUTH_MODE", "").lower() == "disabled":
        return None
    if os.environ.get("RAY_AUTH_TOKEN"):
        return os.environ["RAY_AUTH_TOKEN"].strip()
    path = Path(os.environ.get("RAY_AUTH_TOKEN_PATH") or Path.home() / ".ray" / "auth_token")
    try:
        return path.read_text().strip() or None
    except OSError:
        return None


class RayLog:
    """File descriptor 2 (where Ray's C++ core and the processes it starts write) goes to a log
    file while Ray runs; Python's `sys.stderr` keeps the console. `restore` puts both back and
    removes the log if Ray wrote nothing."""

    def __init__(self) -> None:
        self.path = Path(tempfile.gettempdir()) / f"etouch-ray-{os.getpid()}-{int(time.time())}.log"
        sys.stderr.flush()
        self._console_fd = os.dup(2)
        log_fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        os.dup2(log_fd, 2)
        os.close(log_fd)
        self._stderr = sys.stderr
        sys.stderr = open(self._console_fd, "w", buffering=1, closefd=False, encoding=getattr(self._stderr, "encoding", None))

    def restore(self) -> None:
        sys.stderr.flush()
        os.dup2(self._console_fd, 2)
        os.close(self._console_fd)
        sys.stderr = self._stderr
        with contextlib.suppress(OSError):
            if self.path.stat().st_size == 0:
                self.path.unlink()


class _InitThread(threading.Thread):
    """Runs `ray.init`, then stays alive until the run ends: Ray starts a local instance's processes
    with PR_SET_PDEATHSIG, so they die with the thread that started them. Daemon: a hung init
    must not hold the interpreter's exit."""

    def __init__(self, ray: Any, kw: dict[str, Any]) -> None:
        super().__init__(name="ray-init", daemon=True)
        self.ray, self.kw = ray, kw
        self.error: BaseException | None = None
        self.ready, self.release = threading.Event(), threading.Event()

    def run(self) -> None:
        try:
            self.ray.init(**self.kw)
        except BaseException as exc:  # noqa: BLE001 - reported by the caller, in its thread
            self.error = exc
        finally:
            self.ready.set()
        self.release.wait()


def _init(ray: Any, *, address: str | None, workers: int | None, log: RayLog) -> _InitThread:
    """`ray.init` against a deadline; one line naming the log when it fails or does not answer."""
    kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    if address is None:
        # Ray starts its workers at nice 15: on a busy machine they then lose every core to normal
        # processes (measured 1.7x the pool's time per file); a local run's workers are the work
        os.environ.setdefault("RAY_worker_niceness", "0")
        kw.update(address="local", num_cpus=workers or os.cpu_count() or 1)
        where, deadline_s = "a local Ray instance", LOCAL_START_TIMEOUT_S
    else:
        _check_address(address)
        kw.update(address=address)
        where, deadline_s = f"the Ray cluster at {address}", CONNECT_TIMEOUT_S
    thread = _InitThread(ray, kw)
    thread.start()
    if not thread.ready.wait(deadline_s):
        raise InvalidDataError(f"cannot start or join {where}: no answer within {deadline_s:g} s; Ray's messages: {log.path}")
    if thread.error is not None:
        thread.release.set()
        first = (str(thread.error).strip().splitlines() or [type(thread.error).__name__])[0]
        raise InvalidDataError(f"cannot start or join {where}: {first}; Ray's messages: {log.path}")
    return thread


class RayEngine:
    """Actors on a Ray cluster (joined with `address`, or a local instance started and stopped here)."""

    def __init__(self, *, address: str | None, workers: int | None, files: int, model_dir: Path | None,
                 options: ClassifyOptions, decisions: Path | None) -> None:
        self.ray = ray = import_ray()
        one_thread()  # a local instance's workers inherit the environment
        self.log = RayLog()
        self._init: _InitThread | None = None
        try:
            self._init = _init(ray, address=address, workers=workers, log=self.log)
            cpus = int(ray.cluster_resources().get("CPU", 1))
            nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
            n = max(1, min(workers or cpus, cpus, files))
            self.where = f"{n} Ray worker(s) on {nodes} node(s)"
            actor_cls = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=0)(FileWorker)
            self._model = ray.put(_model_files(model_dir))
            self._idle = [actor_cls.remote(options, None if decisions is None else str(decisions)) for _ in range(n)]
            self._busy: dict[Any, Any] = {}  # run ref -> actor
            self._restarting: dict[Any, Any] = {}  # ping ref -> actor whose process died
        except BaseException:
            self.close()
            raise

    @property
    def log_path(self) -> Path:
        return self.log.path

    def check_writable(self, dirs: list[str]) -> str | None:
        """Every worker's own view: on other nodes the shared filesystem may be mounted read-only."""
        return next((p for p in self.ray.get([a.probe.remote(dirs) for a in self._idle]) if p), None)

    def submit(self, src: Path, dst: Path) -> Any:
        actor = self._idle.pop()  # absolute paths: a worker does not share this process's directory
        ref = actor.run.options(enable_task_events=False).remote([self._model], str(Path(src).absolute()), str(Path(dst).absolute()))
        self._busy[ref] = actor
        return ref

    def idle(self) -> int:
        return len(self._idle)

    def wait(self, handles: list[Any], timeout_s: float) -> list[tuple[Any, Any]]:
        """Finished files; an actor whose process died is given work again only once Ray has
        restarted it (a `ping` retried through the restart answers), so a retry is a real attempt."""
        ray = self.ray
        done, _ = ray.wait([*handles, *self._restarting], num_returns=1, timeout=timeout_s)
        out = []
        for ref in done:
            if ref in self._restarting:
                actor = self._restarting.pop(ref)
                with contextlib.suppress(ray.exceptions.RayError):  # gone for good: the others carry on
                    ray.get(ref)
                    self._idle.append(actor)
                continue
            actor = self._busy.pop(ref)
            try:
                outcome = ray.get(ref)
                self._idle.append(actor)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.OutOfMemoryError) as exc:
                outcome = WorkerLost((str(exc).strip().splitlines() or [type(exc).__name__])[0])
                self._restarting[actor.ping.options(max_task_retries=-1).remote()] = actor
            except ray.exceptions.RayError as exc:  # an error inside the file's work itself
                outcome = exc
                self._idle.append(actor)
            out.append((ref, outcome))
        if not self._idle and not self._busy and not self._restarting:
            raise EtouchError(f"every Ray worker died for good ({self.where}); Ray's messages: {self.log.path}")
        return out

    def close(self) -> None:
        try:
            if self._init is not None and self.ray.is_initialized():
                self.ray.shutdown()
        finally:
            if self._init is not None:
                self._init.release.set()
            self.log.restore()
