"""The daemon's telemetry hub: records in, Zenoh and MCAP out; commands and status in.

``Telemetry.offer(record)`` is called from the control tick and never blocks: it appends to a
bounded buffer (full: the record is dropped and counted) and, once per burst, wakes the
writer thread with a ``SimpleQueue.put`` (never blocks, safe from any thread);
``offer_later(make, arg, count)`` queues records the writer builds itself; the tick's go with
``hand_over`` (the same, without the wake-up) and ``wake()`` once its goals are out. The writer
drains the buffer and, record by record, encodes it and puts it on its Zenoh publisher (one
per topic on ``trotd/<robot>/<topic>``, express: sent at once, not batched); then it records
the batch to MCAP and flushes the log when due, at least every ``flush_s`` (its wait for the
next wake-up times out when nothing is offered). One hand-off between the tick and the wire:
the writer wakes after the tick's goals went out (the bus task's turn), and the log's work
comes after the sends. Encoding, compression, file writes and network sends never run on the
event loop.

A slow network never holds up the log: the publishers use ``CongestionControl.DROP``, so a
put waits at most Zenoh's ``wait_before_drop`` (1 ms by default) for room in a congested
link's queue, then Zenoh drops that sample (Zenoh does not say so: such drops are not
counted here; the MCAP log keeps everything). A healthy link never drops: a backlog (the
writer was held up) is sent express for its first EXPRESS_PER_WAKEUP records and batched
after that, so a burst never needs more queue slots than the link has. While the writer is
busy new records wait in the buffer, so memory is bounded. ``run()``, the daemon's
``telemetry`` task, opens the hub and lives until ``aclose()``.

``serve(handle_command, status)`` declares the queryables ``trotd/<robot>/cmd`` and
``trotd/<robot>/status`` and the liveliness tokens ``trotd/<robot>/alive`` and
``trotd/<robot>/alive/<zid>``, the second naming this session's Zenoh id so that clients
can tell the daemon's replies (``Reply.replier_id``) and samples (``Sample.source_info``, put
on every sample here) from anyone else's (telemetry.tools; what that proves, and what only
the router's access control does, is in telemetry.config's ZenohConfig). Zenoh calls back
on its own threads; each query is handed to the loop with ``call_soon_threadsafe``, kept
referenced until the handler's answer is sent, then dropped (finalized). Every query gets an
answer: a payload over MAX_COMMAND_BYTES is refused unread, JSON nested deeper than
MAX_JSON_DEPTH is refused unparsed, and a failure while answering (a bug) is answered
"internal error", its traceback logged once and later ones a line each; every task's outcome
is retrieved.

Not here: parsing commands (daemon/grammar.py) or deciding anything about them.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import inspect
import json
import logging
import queue
import re
import threading
import time
from collections.abc import Awaitable, Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

import zenoh

from trotd.telemetry import schema
from trotd.telemetry.config import TelemetryConfig, zenoh_config
from trotd.telemetry.errors import CommandRefused
from trotd.telemetry.mcap_log import McapDirRecorder, RecordingState

__all__ = ["CommandHandler", "CommandRefused", "Telemetry", "parse_command_payload"]

log = logging.getLogger(__name__)

CommandHandler = Callable[[str | dict, str], Awaitable[dict]]
StatusFunc = Callable[[], dict | Awaitable[dict]]


class CommandGate(Protocol):
    """``gate(querier_id, payload, parse, kind=...)``: a ``cmd`` or ``status`` query's rate
    limit, on Zenoh's thread (daemon/commands.py ``Router.gate``): None lets it through, else
    the refusal's reason."""

    def __call__(
        self,
        querier: str | None,
        data: bytes | None,
        parse: Callable[[bytes], str | dict],
        kind: str = "cmd",
    ) -> str | None: ...


MAX_COMMAND_BYTES = 4096
#: A command is a flat object; deeper JSON is refused before it is parsed, so that no payload
#: can make json.loads recurse (``[`` x 3000 would raise RecursionError).
MAX_JSON_DEPTH = 8
#: Of a refused payload, the command record keeps this much text.
RECORDED_TEXT_CHARS = 200
WRITER_CLOSE_TIMEOUT_S = 10.0
COMMAND_SOURCE = "zenoh"
#: Telemetry samples never block the writer for long (see the module docstring).
PUBLISH_CONGESTION = zenoh.CongestionControl.DROP
#: Records of one wake-up sent express (each at once, in a batch of its own); the rest of a
#: bigger backlog goes batched, so a burst never needs more of the link's queue slots
#: (telemetry.config.TX_QUEUE_DATA_BATCHES) than it has. A tick offers at most 7.
EXPRESS_PER_WAKEUP = 8
_WAKE, _STOP = True, False
_PAD = object()  # offer_later's placeholders in the buffer: one per record after the first
_PADS = (_PAD,) * 64


class _Later:
    """An ``offer_later`` entry: the writer thread calls ``make(arg)`` for its records."""

    __slots__ = ("make", "arg", "count")

    def __init__(self, make: Callable[[Any], Sequence[object]], arg: object, count: int) -> None:
        self.make, self.arg, self.count = make, arg, count



def parse_command_payload(payload: bytes) -> str | dict:
    """A query's payload as a command line (str) or a JSON object (dict); CommandRefused else.

    JSON is recognised by its first character (``{`` or ``[``); anything else is a text line
    for the grammar. The grammar, not this function, decides whether the command is valid.
    Bounded work for any payload: the size is checked first, the nesting depth by a scan
    before json.loads, and every failure of json.loads is a refusal.
    """
    if len(payload) > MAX_COMMAND_BYTES:
        raise CommandRefused(_too_long(len(payload)))
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CommandRefused(f"payload is not UTF-8 (invalid byte at offset {exc.start})") from None
    text = text.strip()
    if not text:
        raise CommandRefused("empty command: expected a command line or a JSON object")
    if text[0] in "{[":
        depth = _json_depth(text)
        if depth > MAX_JSON_DEPTH:
            raise CommandRefused(
                f"malformed JSON: nested too deeply ({depth} levels; a command is a flat object, "
                f"at most {MAX_JSON_DEPTH} levels are read)"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CommandRefused(
                f"malformed JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})"
            ) from None
        except RecursionError:  # not reached within MAX_JSON_DEPTH; kept as the last guard
            raise CommandRefused("malformed JSON: nested too deeply") from None
        except ValueError as exc:  # an integer beyond int's digit limit, say
            raise CommandRefused(f"malformed JSON: {str(exc)[:120]}") from None
        if not isinstance(value, dict):
            raise CommandRefused(f"a JSON command must be an object, got {type(value).__name__}")
        return value
    if "\n" in text or "\r" in text:
        raise CommandRefused("one command per query (the payload has several lines)")
    return text


def _too_long(size: int) -> str:
    return f"command too long: {size} bytes (max {MAX_COMMAND_BYTES})"


_STRING_RE = re.compile(r'"(?:[^"\\]|\\.)*"?')


def _json_depth(text: str) -> int:
    """The deepest nesting of ``[`` and ``{`` in JSON text, strings skipped (an upper bound
    for malformed text). Linear in the text, which is at most MAX_COMMAND_BYTES long."""
    if text.count("[") + text.count("{") <= MAX_JSON_DEPTH:
        return 0  # the common case: cannot be deeper than the bound, nothing to scan
    depth = deepest = 0
    for ch in _STRING_RE.sub("", text):
        if ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def _querier_id(query: zenoh.Query) -> str | None:
    """The querying session's id, when the query carries its source info (a querier sets it
    with ``get(source_info=...)``; zenoh marks the property unstable), else None."""
    try:
        info = query.source_info
        return None if info is None else str(info.source_id.zid)
    except Exception:  # an older or newer zenoh without it: one source for all
        return None


def _answer_bytes(answer: dict) -> bytes:
    try:
        return json.dumps(answer, separators=(",", ":"), default=str).encode()
    except (ValueError, TypeError, RecursionError) as exc:  # a circular answer, say
        log.error("unsendable answer (%s: %s)", type(exc).__name__, exc)
        fallback = {"ok": False, "error": f"internal error: answer not sendable: {exc}"}
        return json.dumps(fallback).encode()


class Telemetry:
    """Telemetry for one daemon run. ``await start()`` (or ``async with``), ``serve``, ``run``.

    ``clock_ns`` stamps the records the hub makes itself (log lines, refused commands); give it
    the daemon's clock so every record in a log is on one time base. ``metadata`` (from
    ``telemetry.runinfo.run_metadata``) goes into every MCAP file of the run, every rotated
    part too, so a log replays as its own robot.
    """

    def __init__(
        self,
        config: TelemetryConfig | None = None,
        *,
        clock_ns: Callable[[], int] = time.time_ns,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        self.config = config if config is not None else TelemetryConfig()
        self._clock_ns = clock_ns
        self.metadata: dict[str, str] = dict(metadata or {})
        self._pending: collections.deque[object] = collections.deque()
        self._limit = self.config.queue_size
        self._dropped = 0
        self._bad = 0
        self._publish_errors = 0
        self._writer_errors = 0
        self._record_errors = 0
        self._log_handlers = 0  # handlers given out: the hub's own warnings reach them
        self._published = 0
        self._last_error: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        # Wake-ups of the writer thread: _WAKE when there are records, _STOP to end. A
        # SimpleQueue's put never blocks and is safe from any thread (and from a tick).
        self._signal: queue.SimpleQueue[bool] = queue.SimpleQueue()
        self._signalled = False  # a wake-up is on its way: offer() need not send another
        self._held = False  # records handed over (hand_over) whose wake-up is still due
        self._writer: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._session: zenoh.Session | None = None
        self._publishers: dict[str, zenoh.Publisher] = {}  # express
        self._batched: dict[str, zenoh.Publisher] = {}  # the same keys, not express
        self._recorder: McapDirRecorder | None = None
        self._queryables: list[zenoh.Queryable] = []
        self._tokens: list[zenoh.LivelinessToken] = []
        self._source_ids: dict[tuple[str, bool], zenoh.EntityGlobalId] = {}  # (topic, express)
        self._handle_command: CommandHandler | None = None
        self._status: StatusFunc | None = None
        self._gate: CommandGate | None = None
        self._queries: set[asyncio.Task[None]] = set()
        self._query_failures = 0  # bugs met while answering a query (see _query_failed)
        # Queries the gate refused, per kind; counted on Zenoh's threads, hence the lock.
        self._refused = {"cmd": 0, "status": 0}
        self._refused_lock = threading.Lock()
        self._started = False
        self._closed = False

    # -- lifecycle -----------------------------------------------------------------------

    async def start(self) -> None:
        """Open the Zenoh session and the MCAP file (off the loop). Idempotent."""
        if self._started:
            return
        if self._closed:
            raise RuntimeError("telemetry is closed")
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="telemetry")
        try:
            await self._loop.run_in_executor(self._executor, self._open)
        except BaseException:
            await self._loop.run_in_executor(self._executor, self._close_outputs)
            self._executor.shutdown(wait=True)
            if self._recorder is not None:  # a run that never started leaves no empty log
                for path in self._recorder.paths:
                    path.unlink(missing_ok=True)
                self._recorder = None
            raise
        self._started = True
        self._writer = threading.Thread(
            target=self._writer_loop, name="telemetry-writer", daemon=True
        )
        self._writer.start()  # records offered before start are waiting with their wake-up

    def _open(self) -> None:
        cfg = self.config
        if cfg.mcap.enabled:
            self._recorder = McapDirRecorder(
                cfg.mcap.dir,
                cfg.robot,
                chunk_size=cfg.mcap.chunk_size,
                flush_s=cfg.mcap.flush_s,
                rotate_mb=cfg.mcap.rotate_mb,
                message_index=cfg.mcap.message_index,
                metadata=self.metadata,
                on_state=self._on_recording_state,
            )
        if cfg.zenoh.enabled:
            self._session = zenoh.open(zenoh_config(cfg.zenoh))
            for topic in schema.TOPICS:
                for publishers, express in ((self._publishers, True), (self._batched, False)):
                    publisher = publishers[topic] = self._session.declare_publisher(
                        cfg.key(topic),
                        encoding=zenoh.Encoding.APPLICATION_JSON,
                        congestion_control=PUBLISH_CONGESTION,
                        express=express,
                    )
                    self._source_ids[topic, express] = publisher.id

    async def __aenter__(self) -> Telemetry:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    @property
    def log_path(self) -> Path | None:
        """The MCAP file being written (None when recording is off or not started)."""
        return self._recorder.path if self._recorder is not None else None

    @property
    def session(self) -> zenoh.Session | None:
        return self._session

    def publisher(self, topic: str) -> zenoh.Publisher | None:
        """The Zenoh publisher of a topic (None without Zenoh): for matching status, benches."""
        return self._publishers.get(topic)

    @property
    def dropped(self) -> int:
        """Records offered while the buffer was full (never published nor recorded)."""
        return self._dropped

    def stats(self) -> dict[str, Any]:
        """Counters for the status answer and the loop record."""
        return {
            "dropped": self._dropped,
            "pending": len(self._pending),
            "published": self._published,
            "bad_records": self._bad,
            "publish_errors": self._publish_errors,
            "record_errors": self._record_errors,
            "writer_errors": self._writer_errors,
            "log": str(self.log_path) if self.log_path else None,
            "recording": self._recording_text(),
            "not_recorded": self._recorder.not_recorded if self._recorder is not None else 0,
            "recording_pauses": self._recorder.pauses if self._recorder is not None else 0,
            "last_error": self._last_error,
            "queries_refused": dict(self._refused),  # by the rate limit (the gate)
        }

    def _recording_text(self) -> str:
        recorder = self._recorder
        if recorder is None:
            return "off"
        paused = recorder.paused
        return "on" if paused is None else f"paused: {paused}"

    def _on_recording_state(self, state: RecordingState) -> None:
        """The recorder paused (a write failed: a full disk) or resumed, in the writer thread.

        Said once each time, on every channel: a warning on stderr (logging), a ``fault``
        record (active while paused), a ``log`` record, and ``stats()["recording"]`` in the
        status answer. The loop never hears of it: a full disk is no reason to stop walking.
        """
        if state.paused:
            self._last_error = f"record: {state.message}"
        log.warning("telemetry: %s", state.message)
        now_ns = self._clock_ns()
        self.offer(schema.FaultRecord(now_ns, "recording", state.message, None, state.paused))
        if not self._log_handlers:  # else the warning above reaches the log topic itself
            self.offer(schema.LogRecord(now_ns, "WARNING", state.message, log.name))

    # -- records in ----------------------------------------------------------------------

    def offer(self, record: object) -> None:
        """Queue a record for publishing and recording. Never blocks; drops when full."""
        pending = self._pending
        if len(pending) >= self._limit:
            self._dropped += 1
            return
        pending.append(record)
        if not self._signalled:  # else the writer is already due to drain the buffer
            self._signalled = True
            self._signal.put(_WAKE)

    def offer_later(self, make: Callable[[Any], Sequence[object]], arg: object,
                    count: int) -> None:
        """Queue the ``count`` records ``make(arg)`` gives, built by the writer thread in
        their place among the records offered: the control tick hands over a snapshot of
        what it computed and building its records costs the loop nothing (issue 10).
        ``make`` must be pure and ``arg`` not changed afterwards. Never blocks; counted as
        ``count`` records against the buffer, and what does not fit is dropped and counted
        (the first ones are kept), as ``offer`` of each would."""
        self.hand_over(make, arg, count)
        self.wake()

    def hand_over(self, make: Callable[[Any], Sequence[object]], arg: object,
                  count: int) -> None:
        """``offer_later`` without the writer's wake-up (no syscall): the control tick's
        hand-over, on the loop's thread only. Whoever comes after the tick calls ``wake()``:
        the bus task once the tick's SYNC_WRITE is out (daemon/app.py), so the woken writer
        never competes for the GIL before the goals are on the wire (issue 10). A hand-over
        never waits longer than the next one, which wakes the writer for it if nobody did
        (a bus task busy or gone); records offered meanwhile wake it as always (``offer``),
        and ``aclose()`` writes whatever is left."""
        if self._held:  # the hand-over before was never woken: its records go now
            self.wake()
        pending = self._pending
        keep = min(count, self._limit - len(pending))
        if keep < count:
            self._dropped += count - max(keep, 0)
            if keep <= 0:
                return
        # One entry holds the records; placeholders keep the buffer's length a count of them.
        pending.append(_Later(make, arg, keep))
        if keep > 1:
            pending.extend(_PADS[:keep - 1])
        self._held = True

    def wake(self) -> None:
        """Wake the writer for the records handed over (``hand_over``), if any wait: on the
        loop's thread. Cheap when none do; never blocks."""
        if self._held:
            self._held = False
            if not self._signalled:  # else the writer is already due to drain the buffer
                self._signalled = True
                self._signal.put(_WAKE)

    def log_handler(self, level: int = logging.INFO) -> logging.Handler:
        """A logging.Handler that offers every log line as a LogRecord on the ``log`` topic."""
        self._log_handlers += 1
        return _LogHandler(self, level)

    # -- the task ------------------------------------------------------------------------

    async def run(self) -> None:
        """The daemon's ``telemetry`` task: open the hub (if not yet), live until ``aclose()``.

        The work is done by the writer thread; this task is how the daemon owns the hub's
        lifetime. Runs until cancelled or until ``aclose()``.
        """
        await self.start()
        assert self._stopped is not None
        await self._stopped.wait()

    def _drain(self) -> list[object]:
        pending = self._pending
        # popleft, not list()+clear(): another thread (a log handler) may append meanwhile.
        batch = [pending.popleft() for _ in range(len(pending))]
        if not any(type(item) is _Later for item in batch):
            return batch
        records: list[object] = []
        for item in batch:
            if item is _PAD:
                continue
            if type(item) is _Later:
                try:
                    made = item.make(item.arg)  # type: ignore[attr-defined]
                except Exception as exc:  # a bug in the maker: its records are bad records
                    self._bad += item.count  # type: ignore[attr-defined]
                    self._last_error = f"bad record: {type(exc).__name__}: {exc}"
                    continue
                records.extend(made[:item.count])  # type: ignore[attr-defined]
            else:
                records.append(item)
        return records

    def _writer_loop(self) -> None:
        """Writer thread: at every wake-up drain the buffer and write it; flush when due.

        A failure in the writer is logged and counted, never raised: telemetry must not take
        the daemon down. Ends at _STOP; aclose() writes what was offered after it.
        """
        wakeups = self._signal
        while True:
            wait = self._recorder.flush_in_s() if self._recorder is not None else None
            try:
                token = wakeups.get(timeout=wait)
            except queue.Empty:  # nothing offered: still flush the log on time
                token = _WAKE
            if token is _STOP:
                return
            # Cleared before draining: a record offered from now on sends a new wake-up.
            self._signalled = False
            try:
                self._write(self._drain())
            except Exception as exc:  # a bug in the writer: report it, keep going
                self._writer_errors += 1
                self._last_error = f"writer: {type(exc).__name__}: {exc}"
                if self._writer_errors == 1:
                    log.exception("telemetry writer failed (further failures are counted)")

    def _write(self, batch: list[object]) -> None:
        """Encode and publish each record, then record the batch; flush when due."""
        publishers, express = self._publishers, True
        encoded: list[tuple[str, bytes, int]] = []
        for i, record in enumerate(batch):
            if i == EXPRESS_PER_WAKEUP:
                publishers, express = self._batched, False  # one link, one queue: in order
            try:
                topic = schema.topic_of(record)
                payload = schema.to_json(record)
                stamp_ns = record.stamp_ns  # type: ignore[attr-defined]
                if type(stamp_ns) is not int:
                    raise TypeError(f"{topic}: stamp_ns {stamp_ns!r} is not an integer")
            except (TypeError, ValueError, AttributeError) as exc:
                self._bad += 1
                self._last_error = f"bad record: {exc}"
                continue
            # Published before anything is recorded: the log's work is off the wire's path.
            publisher = publishers.get(topic)
            if publisher is not None:
                try:
                    # The source (this session's id) on every sample: a client shows a
                    # sample only when its source holds the robot's token (tools.monitor).
                    source = zenoh.SourceInfo(self._source_ids[topic, express], self._published)
                    publisher.put(payload, source_info=source)
                    self._published += 1
                except zenoh.ZError as exc:
                    self._publish_errors += 1
                    self._last_error = f"publish {topic}: {exc}"
            encoded.append((topic, payload, stamp_ns))
        recorder = self._recorder
        if recorder is None:
            return
        try:
            for topic, payload, stamp_ns in encoded:
                recorder.record(topic, payload, stamp_ns)
            recorder.maybe_flush()
        except OSError as exc:
            self._record_errors += 1
            self._last_error = f"record: {exc}"

    # -- commands and status in ----------------------------------------------------------

    def serve(
        self, handle_command: CommandHandler, status: StatusFunc, gate: CommandGate | None = None
    ) -> None:
        """Answer ``trotd/<robot>/cmd`` and ``.../status``; declare ``.../alive``.

        ``handle_command(command, source)`` gets a text line (str) or a JSON object (dict) and
        returns the answer, ``{"ok": True, ...}`` or ``{"ok": False, "error": "..."}``.
        ``status()`` returns the current state as a dict (it may be a coroutine function).
        ``gate`` judges each ``cmd`` and ``status`` query on Zenoh's thread before it reaches
        the loop: a refused one is answered there (a short error, not the state), so a flood
        costs the loop nothing; the refusals are counted in ``stats()["queries_refused"]``.
        Call after ``start()``, on the loop. Without Zenoh (disabled) this does nothing.
        """
        if not self._started:
            raise RuntimeError("serve() before start()")
        self._handle_command = handle_command
        self._status = status
        self._gate = gate
        if self._session is None:
            return
        cfg = self.config
        self._queryables.append(
            self._session.declare_queryable(cfg.key("cmd"), self._on_query("cmd"), complete=True)
        )
        self._queryables.append(
            self._session.declare_queryable(
                cfg.key("status"), self._on_query("status"), complete=True
            )
        )
        liveliness = self._session.liveliness()
        # alive: the daemon is up (DESIGN 5); alive/<zid>: which session is the daemon. The
        # liveliness API says nothing of a token's holder (a liveliness reply carries neither
        # replier_id nor source_info), so the holder names itself in the key.
        self._tokens.append(liveliness.declare_token(cfg.key("alive")))
        self._tokens.append(liveliness.declare_token(f"{cfg.key('alive')}/{self._session.zid()}"))

    def _on_query(self, kind: str) -> Callable[[zenoh.Query], None]:
        loop = self._loop
        assert loop is not None

        key = self.config.key(kind)

        def callback(query: zenoh.Query) -> None:  # a Zenoh thread
            try:
                payload = query.payload
                size = len(payload) if payload is not None else 0
                # A payload over the bound is never copied: its size is all the refusal needs.
                data: bytes | None = b""
                if payload is not None:
                    data = payload.to_bytes() if size <= MAX_COMMAND_BYTES else None
            except Exception as exc:  # nothing may escape into Zenoh's thread (a traceback)
                self._reply(query, key, {"ok": False, "error": f"unreadable query: {exc}"[:300]})
                return
            gate = self._gate
            if gate is not None:
                try:
                    refused = gate(_querier_id(query), data, parse_command_payload, kind)
                except Exception as exc:  # a bug in the gate: answered, never raised here
                    refused = f"internal error: {type(exc).__name__}: {exc}"[:300]
                if refused is not None:  # answered here: the loop never hears of it
                    with self._refused_lock:
                        self._refused[kind] += 1
                    self._reply(query, key, {"ok": False, "error": refused})
                    return
            try:
                loop.call_soon_threadsafe(self._begin_query, kind, key, query, data, size)
            except RuntimeError:  # the loop is closed: answer here and let the query go
                self._reply(query, key, {"ok": False, "error": "daemon is shutting down"})

        return callback

    def _begin_query(
        self, kind: str, key: str, query: zenoh.Query, data: bytes | None, size: int
    ) -> None:
        # A loop callback: whatever happens, the query is answered here or by its task, and
        # the task's outcome is retrieved by _query_done (never "exception never retrieved").
        try:
            if self._closed:
                self._reply(query, key, {"ok": False, "error": "daemon is shutting down"})
                return
            coro = self._answer_cmd(data, size) if kind == "cmd" else self._answer_status()
            # The task holds the query until it is answered; Zenoh finalizes it on drop().
            task = asyncio.ensure_future(self._answer(query, key, coro))
        except Exception as exc:
            self._reply(query, key, self._query_failed(kind, exc))
            return
        self._queries.add(task)
        task.add_done_callback(self._query_done)

    def _query_done(self, task: asyncio.Task[None]) -> None:
        self._queries.discard(task)
        if not task.cancelled() and (exc := task.exception()) is not None:  # retrieved here
            self._query_failed("query", exc)  # _answer replies first: only a bug gets here

    def _query_failed(self, what: str, exc: BaseException) -> dict:
        """Report a failure met while answering (a bug here or in a handler): its traceback
        once, then one line each, counted; returns the answer the querier gets."""
        self._query_failures += 1
        self._last_error = f"{what}: {type(exc).__name__}: {exc}"[:300]
        if self._query_failures == 1:
            log.error("%s failed (later failures: one line each)", what, exc_info=exc)
        else:
            log.error("%s failed (%d so far): %s", what, self._query_failures, self._last_error)
        return {"ok": False, "error": f"internal error: {type(exc).__name__}: {exc}"[:300]}

    async def _answer(self, query: zenoh.Query, key: str, coro: Awaitable[dict]) -> None:
        try:
            answer = await coro
        except asyncio.CancelledError:
            self._reply(query, key, {"ok": False, "error": "daemon is shutting down"})
            raise
        except Exception as exc:  # a bug in the hub's own handling: still an answer
            answer = self._query_failed("answering a query", exc)
        self._reply(query, key, answer)

    async def _answer_cmd(self, data: bytes | None, size: int) -> dict:
        handler = self._handle_command
        assert handler is not None
        try:
            if data is None:
                raise CommandRefused(_too_long(size))
            command = parse_command_payload(data)
        except CommandRefused as exc:
            error = str(exc)
            answer = {"ok": False, "error": error}
            if data is None:
                text = f"({size} bytes, not read)"
            else:
                text = data[: 4 * RECORDED_TEXT_CHARS].decode("utf-8", "replace")
            self.offer(
                schema.CommandRecord(
                    self._clock_ns(),
                    COMMAND_SOURCE,
                    text[:RECORDED_TEXT_CHARS],
                    False,
                    error,
                )
            )
            return answer
        timeout = self.config.command_timeout_s
        try:
            async with asyncio.timeout(timeout):
                answer = await handler(command, COMMAND_SOURCE)
        except TimeoutError:
            return {"ok": False, "error": f"no answer from the controller within {timeout:g} s"}
        except Exception as exc:
            return self._query_failed(f"command handler on {str(command)[:80]!r}", exc)
        if not isinstance(answer, dict) or not isinstance(answer.get("ok"), bool):
            return {"ok": False, "error": f"internal error: handler answered {answer!r:.200}"}
        return answer

    async def _answer_status(self) -> dict:
        status = self._status
        assert status is not None
        try:
            value = status()
            if inspect.isawaitable(value):
                async with asyncio.timeout(self.config.command_timeout_s):
                    value = await value
        except Exception as exc:
            return self._query_failed("status", exc)
        if not isinstance(value, dict):
            return {"ok": False, "error": f"internal error: status answered {value!r:.200}"}
        answer = {"ok": True, **value}
        answer.setdefault("telemetry", self.stats())
        return answer

    def _reply(self, query: zenoh.Query, key: str, answer: dict) -> None:
        # On the loop: a reply is one small message to a querier that is waiting for it.
        # The reply goes on the queryable's own key: the query's may be a glob (trotd/*/cmd).
        try:
            query.reply(key, _answer_bytes(answer), encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception as exc:  # ZError: the querier left; anything else must not escape
            self._last_error = f"reply: {exc}"
        finally:
            with contextlib.suppress(zenoh.ZError):
                query.drop()

    # -- shutdown ------------------------------------------------------------------------

    async def aclose(self) -> None:
        """Stop answering, publish and record what is left, finish the log, close Zenoh."""
        if self._closed:
            return
        self._closed = True
        if not self._started:
            return
        loop = self._loop
        assert loop is not None and self._executor is not None and self._stopped is not None
        self._stopped.set()  # a run() still waiting returns
        for queryable in self._queryables:
            with contextlib.suppress(zenoh.ZError):
                queryable.undeclare()
        self._queryables.clear()
        for token in self._tokens:
            with contextlib.suppress(zenoh.ZError):
                token.undeclare()
        self._tokens.clear()
        for task in list(self._queries):
            task.cancel()
        if self._queries:
            await asyncio.gather(*self._queries, return_exceptions=True)
        try:
            await loop.run_in_executor(self._executor, self._stop_writer)
        finally:
            await loop.run_in_executor(self._executor, self._close_outputs)
            self._executor.shutdown(wait=True)

    def _stop_writer(self) -> None:
        """End the writer thread after what it was woken for, then write what is left."""
        writer = self._writer
        if writer is not None:
            self._signal.put(_STOP)
            writer.join(timeout=WRITER_CLOSE_TIMEOUT_S)
            if writer.is_alive():
                # Stuck (in Zenoh?): the recorder is still its own. Left unfinished, the log
                # reads up to its last flush; the thread, a daemon thread, writes no more.
                self._last_error = "writer: did not stop in time"
                log.error("telemetry writer did not stop within %g s", WRITER_CLOSE_TIMEOUT_S)
                self._recorder = None
                return
            self._writer = None
        self._write(self._drain())

    def _close_outputs(self) -> None:
        try:
            if self._recorder is not None:
                self._recorder.close()
        finally:
            for publisher in [*self._publishers.values(), *self._batched.values()]:
                with contextlib.suppress(zenoh.ZError):
                    publisher.undeclare()
            self._publishers.clear()
            self._source_ids.clear()
            self._batched.clear()
            if self._session is not None:
                self._session.close()
                self._session = None


class _LogHandler(logging.Handler):
    """Offers log lines to a Telemetry as LogRecords (from any thread)."""

    def __init__(self, telemetry: Telemetry, level: int) -> None:
        super().__init__(level)
        self._telemetry = telemetry

    def emit(self, record: logging.LogRecord) -> None:
        try:
            message = record.getMessage()
            if record.exc_info and record.exc_info[1] is not None:
                message = f"{message}: {type(record.exc_info[1]).__name__}: {record.exc_info[1]}"
            self._telemetry.offer(
                schema.LogRecord(
                    self._telemetry._clock_ns(), record.levelname, message, record.name
                )
            )
        except Exception:
            self.handleError(record)
