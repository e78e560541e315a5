"""ROS-free QTM stream client: one asyncio loop in a background thread around the `qtm_rt` SDK.

Connects, reads the 6D body names, streams the chosen component and hands every decoded frame to
a callback (in the loop thread, straight from the SDK's packet callback: no extra hop). Any
failure (connection refused, version refused, malformed XML, missing body, inconsistent packet,
QTM not measuring, connection closed, stream stalled) ends the session with a status naming the
problem, and the client reconnects with exponential backoff until stopped. Frames are only ever
delivered as they arrive: nothing is cached or replayed, so a consumer can never see stale poses.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import qtm_rt
from qtm_rt.packet import QRTComponentType, QRTEvent

from mocap_bridge.conversion import (
    COMPONENTS,
    QUALISYS_STANDARD_EULER,
    BodySample,
    BodySelection,
    BridgeConfigError,
    ProtocolError,
    QtmParameters,
    StreamGaps,
    check_packet_layout,
    decode_component,
    normalize_component,
    normalize_stream_rate,
    parse_parameters_xml,
    select_bodies,
    stream_divisor,
)

_STOP_EVENTS = {
    QRTEvent.EventConnectionClosed,
    QRTEvent.EventCaptureStopped,
    QRTEvent.EventRTfromFileStopped,
    QRTEvent.EventQTMShuttingDown,
}


class State(enum.Enum):
    """Client state, as reported in diagnostics."""

    STOPPED = "stopped"
    CONNECTING = "connecting"
    STREAMING = "streaming"
    NOT_MEASURING = "not measuring"
    DISCONNECTED = "disconnected"
    ERROR = "error"


@dataclass(frozen=True)
class StreamConfig:
    """Connection and stream settings (validated by `validate`)."""

    host: str = "127.0.0.1"
    port: int = 22223
    version: str = "1.25"
    stream_rate: str = "allframes"
    component: str = "6d"
    bodies: tuple[str, ...] = ()
    rename: dict[str, str] = field(default_factory=dict)
    command_timeout: float = 5.0
    first_frame_timeout: float = 2.0
    stall_timeout: float = 1.0
    max_held_silence: float = 30.0
    backoff_initial: float = 0.5
    backoff_max: float = 5.0
    backoff_factor: float = 2.0

    def validate(self) -> StreamConfig:
        """Normalised copy; raises BridgeConfigError naming a bad value."""
        if not 0 < self.port < 65536:
            raise BridgeConfigError(f"port {self.port} is not a TCP port (1..65535)")
        parts = self.version.strip().split(".")
        if len(parts) != 2 or not all(p.isdigit() for p in parts):
            raise BridgeConfigError(f"version {self.version!r} is not of the form 'major.minor'")
        for name in (
            "command_timeout", "first_frame_timeout", "stall_timeout", "max_held_silence",
            "backoff_initial",
        ):  # fmt: skip
            if getattr(self, name) <= 0:
                raise BridgeConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.backoff_max < self.backoff_initial or self.backoff_factor < 1.0:
            raise BridgeConfigError(
                "reconnect backoff needs max >= initial delay and factor >= 1, got "
                f"initial {self.backoff_initial}, max {self.backoff_max}, "
                f"factor {self.backoff_factor}"
            )
        return StreamConfig(
            host=self.host.strip(),
            port=self.port,
            version=self.version.strip(),
            stream_rate=normalize_stream_rate(self.stream_rate),
            component=normalize_component(self.component),
            bodies=tuple(b.strip() for b in self.bodies if b.strip()),
            rename=dict(self.rename),
            command_timeout=self.command_timeout,
            first_frame_timeout=self.first_frame_timeout,
            stall_timeout=self.stall_timeout,
            max_held_silence=self.max_held_silence,
            backoff_initial=self.backoff_initial,
            backoff_max=self.backoff_max,
            backoff_factor=self.backoff_factor,
        )


class Frame(NamedTuple):
    """One decoded frame of the selected bodies."""

    frame_number: int
    timestamp_us: int
    bodies: list[BodySample]  # parallel to Session.selection.names
    received_ns: int  # time.monotonic_ns() when the SDK handed the packet over


@dataclass(frozen=True)
class Session:
    """What one connection learned from QTM."""

    parameters: QtmParameters
    selection: BodySelection
    frame_step: int  # expected frame-number step for the stream rate


class _SessionEndError(Exception):
    def __init__(self, state: State, message: str) -> None:
        super().__init__(message)
        self.state = state
        self.message = message


class _SdkLogCapture(logging.Handler):
    """Keeps the SDK's last error (qtm_rt.connect logs refusals instead of raising)."""

    def __init__(self) -> None:
        super().__init__(level=logging.WARNING)
        self.last: str = ""

    def emit(self, record: logging.LogRecord) -> None:
        self.last = record.getMessage()


_SDK_LOG = _SdkLogCapture()
logging.getLogger("qtm_rt").addHandler(_SDK_LOG)


class _TrackingLoop:
    """Event-loop proxy that remembers the transport `qtm_rt.connect` opens.

    `qtm_rt.connect` returns None (and keeps the socket open) when QTM refuses the protocol
    version; this lets the client close that socket instead of leaking one per retry.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self.transport: asyncio.BaseTransport | None = None

    def __getattr__(self, name: str) -> object:
        return getattr(self._loop, name)

    async def create_connection(self, *args: object, **kwargs: object) -> tuple[object, object]:
        transport, protocol = await self._loop.create_connection(*args, **kwargs)  # type: ignore[call-overload]
        self.transport = transport
        return transport, protocol


class QtmStreamClient:
    """Stream QTM 6DOF frames to `on_frame` until `stop()`, reconnecting with backoff."""

    def __init__(
        self,
        config: StreamConfig,
        on_frame: Callable[[Frame], None],
        on_status: Callable[[State, str], None] | None = None,
        on_session: Callable[[Session], None] | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        """``clock`` (seconds; e.g. the ROS clock): the stream stalls only when it ran on too.

        A simulated lab whose time stands still (its physics held) sends no frames and is not
        stalled; a real QTM's clock is the wall clock. Without ``clock``, wall time only.
        """
        self.config = config.validate()
        self._clock = clock
        self._last_frame_clock = 0.0
        self._on_frame = on_frame
        self._on_status = on_status
        self._on_session = on_session
        self.state = State.STOPPED
        self.message = ""
        self.sessions = 0
        self.frames = 0
        self.frame_errors = 0
        self.session: Session | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._last_frame_monotonic = 0.0
        self.longest_gap = 0.0  # wall seconds between two frames of one session, the longest
        # every gap between frames of a session, on the wall and on `clock` (the stall figures)
        self.gaps = StreamGaps(max_held_silence=self.config.max_held_silence)
        self.stalls = 0  # sessions ended as "stream stalled"

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Run the client loop in a background thread."""
        if self._thread is not None:
            return
        loop = asyncio.new_event_loop()
        self._loop = loop
        started = threading.Event()

        def run() -> None:
            asyncio.set_event_loop(loop)
            self._stop = asyncio.Event()
            started.set()
            try:
                loop.run_until_complete(self._main())
            finally:
                with contextlib.suppress(Exception):
                    loop.run_until_complete(loop.shutdown_asyncgens())
                loop.close()

        self._thread = threading.Thread(target=run, name="qtm-client", daemon=True)
        self._thread.start()
        started.wait()

    def stop(self, timeout: float = 5.0) -> None:
        """Disconnect and stop the loop thread."""
        loop, thread, stop = self._loop, self._thread, self._stop
        if loop is None or thread is None or stop is None:
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(stop.set)
        thread.join(timeout)
        self._thread = None
        self._loop = None
        self.state, self.message = State.STOPPED, "stopped"  # no callback: the owner is going away

    # ------------------------------------------------------------------ internals
    def _set_state(self, state: State, message: str) -> None:
        self.state = state
        self.message = message
        if self._on_status is not None:
            with contextlib.suppress(Exception):
                self._on_status(state, message)

    async def _main(self) -> None:
        assert self._stop is not None
        delay = self.config.backoff_initial
        while not self._stop.is_set():
            frames_before = self.frames
            try:
                await self._session()
            except _SessionEndError as end:
                if not self._stop.is_set():
                    self._set_state(end.state, end.message)
            except (BridgeConfigError, ProtocolError) as exc:
                self._set_state(State.ERROR, str(exc))
            except Exception as exc:  # any SDK surprise: report, back off, retry
                self._set_state(State.ERROR, f"{type(exc).__name__}: {exc}")
            if self._stop.is_set():
                break
            if self.frames > frames_before:  # the session streamed: start the backoff afresh
                delay = self.config.backoff_initial
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), delay)
            delay = min(delay * self.config.backoff_factor, self.config.backoff_max)

    async def _session(self) -> bool:
        cfg = self.config
        loop = asyncio.get_running_loop()
        assert self._stop is not None
        where = f"{cfg.host}:{cfg.port}"
        self._set_state(State.CONNECTING, f"connecting to QTM at {where} (protocol {cfg.version})")
        closed: asyncio.Future[BaseException | None] = loop.create_future()
        stop_event: asyncio.Future[QRTEvent] = loop.create_future()

        def on_disconnect(exc: BaseException | None) -> None:
            if not closed.done():
                closed.set_result(exc)

        def on_event(event: QRTEvent) -> None:
            if event in _STOP_EVENTS and not stop_event.done():
                stop_event.set_result(event)

        _SDK_LOG.last = ""
        tracking = _TrackingLoop(loop)
        connection = await qtm_rt.connect(
            cfg.host,
            cfg.port,
            version=cfg.version,
            on_disconnect=on_disconnect,
            on_event=on_event,
            timeout=cfg.command_timeout,
            loop=tracking,
        )
        if connection is None:
            if tracking.transport is not None:
                tracking.transport.close()
            reason = _SDK_LOG.last or "no reason given"
            if "version" in reason.lower():
                raise _SessionEndError(
                    State.ERROR, f"QTM at {where} refused protocol version {cfg.version}: {reason}"
                )
            raise _SessionEndError(
                State.DISCONNECTED, f"cannot connect to QTM at {where}: {reason}"
            )
        try:
            return await self._stream(connection, closed, stop_event)
        finally:
            if connection.has_transport():
                connection.disconnect()

    async def _stream(
        self,
        connection: qtm_rt.QRTConnection,
        closed: asyncio.Future[BaseException | None],
        stop_event: asyncio.Future[QRTEvent],
    ) -> bool:
        cfg = self.config
        assert self._stop is not None
        xml = await connection.get_parameters(["general", "6d"])
        parameters = parse_parameters_xml(xml)
        if not parameters.body_names:
            raise BridgeConfigError("QTM has no 6DOF bodies defined (The_6D lists none)")
        selection = select_bodies(parameters.body_names, cfg.bodies, cfg.rename)
        euler = cfg.component.startswith("6deuler")
        if euler and parameters.euler not in (None, QUALISYS_STANDARD_EULER):
            raise BridgeConfigError(
                f"QTM uses a custom Euler definition {parameters.euler}; the bridge decodes only "
                "the Qualisys standard (roll, pitch, yaw): use component 6D instead"
            )
        session = Session(
            parameters, selection, stream_divisor(cfg.stream_rate, parameters.frequency)
        )
        self.session = session
        self.sessions += 1
        if self._on_session is not None:
            self._on_session(session)

        body_count = len(parameters.body_names)
        indices = selection.indices
        component = cfg.component
        first: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        problem: list[ProtocolError] = []
        component_type = QRTComponentType(COMPONENTS[component][1])

        def on_packet(packet: qtm_rt.QRTPacket) -> None:
            received = time.monotonic_ns()
            if problem:
                return
            try:
                check_packet_layout(packet.data, component, body_count)
                offset = packet.components[component_type] + 8  # SDK: after size+type words
                samples = decode_component(packet.data, offset, component, body_count, indices)
            except ProtocolError as exc:
                problem.append(exc)
                connection.disconnect()
                return
            now = time.monotonic()
            if first.done():  # the longest wall gap between two frames of a session
                self.longest_gap = max(self.longest_gap, now - self._last_frame_monotonic)
            else:
                self.gaps.new_session()
            self._last_frame_monotonic = now
            if self._clock is not None:
                self._last_frame_clock = self._clock()
            self.gaps.update(now, self._last_frame_clock if self._clock is not None else now)
            self.frames += 1
            if not first.done():
                first.set_result(None)
            try:
                self._on_frame(
                    Frame(
                        packet.framenumber,
                        packet.timestamp,
                        samples,
                        received,
                    )
                )
            except Exception:
                self.frame_errors += 1

        try:
            await connection.stream_frames(
                frames=cfg.stream_rate, components=[component], on_packet=on_packet
            )
        except TimeoutError:
            pass  # no data and no NoMoreData: handled as "no first frame" below
        except qtm_rt.QRTCommandException as exc:
            raise _SessionEndError(
                State.ERROR, f"QTM refused StreamFrames {cfg.stream_rate} {component}: {exc}"
            ) from exc
        stopper = asyncio.ensure_future(self._stop.wait())
        try:
            waiters: set[asyncio.Future[Any]] = {first, closed, stopper}
            done, _ = await asyncio.wait(
                waiters,
                timeout=cfg.first_frame_timeout,
                return_when=asyncio.FIRST_COMPLETED,
            )
            if problem:
                raise problem[0]
            if stopper in done:
                return False
            if closed in done:
                raise _SessionEndError(
                    State.DISCONNECTED, f"QTM closed the connection ({closed.result()})"
                )
            if first not in done:
                state = "unknown"
                with contextlib.suppress(Exception):
                    state = (await asyncio.wait_for(connection.get_state(), 1.0)).name
                raise _SessionEndError(
                    State.NOT_MEASURING,
                    f"QTM sends no frames (not measuring? state {state}); retrying with backoff",
                )
            self._set_state(
                State.STREAMING,
                f"streaming {component} {cfg.stream_rate} from {cfg.host}:{cfg.port}: "
                f"{list(selection.names)}",
            )
            while True:
                watched: set[asyncio.Future[Any]] = {closed, stopper, stop_event}
                done, _ = await asyncio.wait(
                    watched,
                    timeout=min(0.1, cfg.stall_timeout / 2),
                    return_when=asyncio.FIRST_COMPLETED,
                )
                if problem:
                    raise problem[0]
                if stopper in done:
                    return True
                if closed in done:
                    raise _SessionEndError(
                        State.DISCONNECTED, f"QTM closed the connection ({closed.result()})"
                    )
                if stop_event in done:
                    raise _SessionEndError(
                        State.NOT_MEASURING, f"QTM stopped measuring ({stop_event.result().name})"
                    )
                silence = self._silence()
                if silence > cfg.stall_timeout:
                    self.stalls += 1
                    raise _SessionEndError(
                        State.DISCONNECTED,
                        f"no frame from QTM for {silence:.1f} s (stream stalled); reconnecting",
                    )
        finally:
            stopper.cancel()


    def _silence(self) -> float:
        """Seconds without a frame: on the wall clock, and on ``clock`` while it stood still.

        A clock that stood still since the last frame (a held simulated lab) excuses the silence
        up to ``max_held_silence`` wall seconds (a lab paused as a whole is then a stall too).
        """
        wall = time.monotonic() - self._last_frame_monotonic
        if self._clock is None or wall > self.config.max_held_silence:
            return wall
        return min(wall, max(0.0, self._clock() - self._last_frame_clock))


def config_from_values(
    host: str,
    port: int,
    version: str,
    stream_rate: str,
    component: str,
    bodies: Sequence[str],
    rename: dict[str, str],
    **timing: float,
) -> StreamConfig:
    """StreamConfig from plain values (validated)."""
    return StreamConfig(
        host=host,
        port=port,
        version=version,
        stream_rate=stream_rate,
        component=component,
        bodies=tuple(bodies),
        rename=rename,
        **timing,
    ).validate()
