"""A live calibration with its files: what the calibrator node does, without ROS.

:class:`LiveCalibration` drives a :class:`~mocap_calib.core.session.CalibrationSession`
from the calibrator's messages (read by attribute, :mod:`mocap_calib.io.messages`: rclpy
messages and test doubles alike) and keeps its files:

- at start-up the calibration store of ``output_dir`` is repaired and its published
  calibration loaded (published again; its static samples are what ``refine`` starts
  from);
- a started calibration records every observation it takes in a new session file (one
  still there is set aside as ``.failed`` or ``.abandoned``, never deleted); a resumed one
  appends to it; a cancelled one renames it ``.cancelled``, a published one ``.done``;
- a calibration that passes its gates is written as one generation of the store with its
  session file, published, then its report is drawn into that generation; one that fails
  them is kept as the store's candidate and the previous calibration is published again.

The node gives it a ``publish(rig, gates_passed, message)`` and a ``log(level, text)``
(``info``, ``warning``, ``error``) callback and a warn-once (key, text) callback for the
stream of bad messages.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mocap_calib.core.errors import MocapCalibError
from mocap_calib.core.geometry.camera import Rig
from mocap_calib.core.session import CalibrationSession, SessionConfig, State, StepOutcome
from mocap_calib.core.static_object import StaticObject
from mocap_calib.core.takes import TakeEnds, TakeSpan, recording_drained
from mocap_calib.io import cdr, messages
from mocap_calib.io.bags import TAKES_TOPIC, TakeRecord
from mocap_calib.io.report import write_report
from mocap_calib.io.results import publish_result
from mocap_calib.io.session_log import SessionFile
from mocap_calib.io.store import CalibrationStore, CurrentCalibration

__all__ = ['LiveCalibration']

Publish = Callable[[Rig, bool, str], None]
Log = Callable[[str, str], None]


class LiveCalibration:
    """One calibrator's session, store and session file (see the module docstring).

    Args:
        cameras: camera names, rig order.
        image_size_px: (width, height) of every camera.
        frame: the static object.
        config: the session settings.
        output_dir: the calibration store's directory (exists, writable).
        session_file: the session file, inside ``output_dir``.
        purpose: what this process is, for the store's lock.
        publish: puts a rig out (``/mocap/rig``; camera_info and tf when its gates passed).
        log: ``log(level, text)``.
        warn_once: ``warn_once(key, text)`` for bad messages.
        default_mode: the mode of a start that gives none.
    """

    def __init__(
        self,
        cameras: tuple[str, ...],
        image_size_px: tuple[int, int],
        frame: StaticObject,
        config: SessionConfig,
        *,
        output_dir: Path,
        session_file: Path,
        purpose: str,
        publish: Publish,
        log: Log,
        warn_once: Log,
        default_mode: str = 'full',
    ) -> None:
        self.out_dir, self.log_path = Path(output_dir), Path(session_file)
        self._publish, self._log, self._once = publish, log, warn_once
        warn = lambda text: log('warning', text)  # noqa: E731
        self.store = CalibrationStore(self.out_dir, purpose=purpose, on_wait=warn, log=warn)
        self.file = SessionFile(self.log_path)
        self._default_mode = default_mode
        self._unit = config.pipeline.gates.unit  # the capture's (gates.unit)
        loaded = self._load_current(cameras)
        self.previous = loaded.rig if loaded else None  # published until a new one passes
        # the unit of the rig refine starts from, and its file (None: no previous one)
        self._previous_unit = (loaded.unit, loaded.path) if loaded else None
        if self._unit_mismatch():
            self._log('warning', self._unit_mismatch())
        self._current_world = loaded.world_frame if loaded else None
        # refine starts from it: with its static samples, or none stored (a wand-only rig)
        usable = loaded is not None and (loaded.static_samples is not None or not loaded.note)
        current = (loaded.rig, loaded.static_samples) if loaded and usable else None
        self._new = lambda: CalibrationSession(
            cameras, (image_size_px,) * len(cameras), frame, config, current=current
        )
        self.session = self._new()
        self._index = {name: i for i, name in enumerate(cameras)}
        self.calibration_id = ''
        self.running = False  # a run is under way: restore the previous one if it fails
        self._takes = TakeEnds('wand')
        self._last_stamp_ns: int | None = None  # stamp of the last matched frame
        self.recording_ends = 0  # replay ends heard (/mocap/replay/end)
        self._ends_at_start = 0  # ... when the calibration under way started
        self.collect_since_s: float | None = None  # when the wand collection began
        self.last_wand_s: float | None = None  # when the last wand frame was taken

    def start_up(self, *, resume: bool) -> None:
        """Publish the previous calibration, and resume the session file if asked."""
        if self.previous is not None:
            self._publish(self.previous, True, 'previous calibration')
        if resume:
            self.resume()

    def _load_current(self, cameras: tuple[str, ...]) -> CurrentCalibration | None:
        try:  # what an interrupted write left (each repair is logged by the store)
            self.store.repair()
        except MocapCalibError as err:
            self._log('error', f'{self.out_dir}: not repaired: {err}')
        try:
            current = self.store.load_current(cameras)
        except MocapCalibError as err:
            self._log('error', f'previous calibration not usable: {err}; not published')
            return None
        if current is not None and current.note:
            self._log('warning', f'previous calibration not usable for refine: {current.note}')
        return current

    def _unit_mismatch(self) -> str:
        """Why ``refine`` cannot start from the previous calibration: its rig's unit is
        not the capture's (``gates.unit``), so every length would be read in the wrong
        unit ('' = the units agree, or there is no previous calibration)."""
        if self._previous_unit is None or self._previous_unit[0] == self._unit:
            return ''
        have, path = self._previous_unit
        return (
            f'{path}: the previous calibration is in {have} (its units), the capture in '
            f'{self._unit} (gates.unit): refine would read its rig in the wrong unit and is '
            f'refused; set the parameter gates.unit to {have}, or run a full calibration'
        )

    def reconfigure(self, config: SessionConfig) -> None:
        """New settings from the next calibration on (:meth:`CalibrationSession.reconfigure`)."""
        self._unit = config.pipeline.gates.unit
        self._new = lambda: CalibrationSession(
            self.session.camera_names, self.session.image_sizes_px, self.session.obj, config,
            current=self.session.current,
        )  # fmt: skip
        if not self.session.reconfigure(config):
            self._log('info', 'the new parameters apply from the next calibration')

    def resume(self) -> None:
        """Resume the session file (a process that died mid-calibration); a file that
        cannot be resumed is set aside (``.unresumable``) and the session stays idle."""
        if not self.log_path.exists():
            self._log('info', f'resume: no session file {self.log_path}; starting idle')
            return
        try:
            records = self.file.read(len(self.session.camera_names))
            self.session.resume(records.header, records.static, records.wand)
            self.file.reopen()
        except MocapCalibError as err:
            kept = self.file.set_aside('.unresumable')
            self.session = self._new()
            self._log('error', f'resume: {err}; the file is kept as {kept}; starting idle')
            return
        self.running = True
        self._log('info', f'resumed {self.log_path}: {len(records.static)} static and '
                  f'{len(records.wand)} wand records ({records.torn_lines} torn line dropped); '
                  f'{self.session.message}')  # fmt: skip
        static = self.session.static_result
        if self.session.collecting and static is not None:
            # The matcher matches with the rig on /mocap/rig: the session's static rig, as
            # the interrupted process had published it (without it every wand frame is
            # dropped for want of a rig, and the session never ends).
            self._publish(static.rig, False, 'static (initial) calibration, resumed')

    # -- messages ------------------------------------------------------------------

    def on_markers(self, msg: Any, *, topic: str = '') -> None:
        """A ``MarkerObservations`` (a message object, or its serialized bytes from
        ``topic``): static capture, or raw blobs while the wand is collected."""
        if self.session.state not in (State.CAPTURING_STATIC, State.COLLECTING_WAND):
            return
        # the topic's camera, else the message's (for the warnings of a refused one)
        name = cdr.topic_camera(topic) or str(getattr(msg, 'camera_name', ''))
        try:
            obs = cdr.read_observation(msg, topic=topic)
            if obs.camera_name not in self._index:
                self._once(f'markers:{obs.camera_name}', 'dropped observations of camera '
                           f'{obs.camera_name!r}: not '
                           f'in the cameras parameter {list(self._index)}')  # fmt: skip
                return
            c = self._index[obs.camera_name]
            taken = self.session.add_markers(c, obs.frame_index, obs.uv_px, stamp_ns=obs.stamp_ns)
        except MocapCalibError as err:
            self._once(f'markers:{name}', f'dropped observations: {err}')
            return
        if taken == 'static':
            self.file.static(c, obs.frame_index, obs.uv_px)
        elif taken == 'repeat':
            self._once(f'markers:repeat:{name}', f'camera {name!r}: frame {obs.frame_index} '
                       'again, dropped (a frame counts once in the static capture)')  # fmt: skip

    def on_matched(self, msg: Any, now_s: float) -> None:
        """A ``MatchedFrame`` (a message object, or its serialized bytes) while the wand
        is collected (``now_s``: a monotonic clock)."""
        if not self.session.collecting:
            return
        try:
            msg = cdr.read_matched_frame(msg, topic='/mocap/matched')
        except MocapCalibError as err:
            self._once('matched', f'dropped matched frame: {err}')
            return
        stamp_ns = messages.stamp_to_ns(msg.header.stamp)
        try:
            if msg.wand_valid:
                names = self.session.camera_names
                uv, mask, length = messages.wand_sample_from_matched(msg, names)
                frame = int(msg.frame_index)
                repeated = self.session.repeated_wand_frames
                # a stamp of 0 is none set: the frame index is all there is
                stamp = stamp_ns or None
                if self.session.add_wand(frame, uv, mask, length, stamp_ns=stamp):
                    self.last_wand_s = now_s
                    self.file.wand(frame, uv, mask, length, stamp)
                elif self.session.repeated_wand_frames > repeated:
                    self._once('matched:repeat', f'wand frame {frame} (stamp {stamp} ns) was '
                               'taken already: dropped (a restarted replay or matcher sends '
                               'frames again; each counts once)')  # fmt: skip
            else:  # kept: a frame that ought to hold a wand and holds none is an outlier
                self.session.add_unmatched(int(msg.frame_index), stamp_ns=stamp_ns or None)
        except MocapCalibError as err:
            self._once('matched', f'dropped matched frame: {err}')
        # the frame that reaches the recorded end of the wand take ends it
        self._last_stamp_ns = stamp_ns
        ended = self._takes.ended(stamp_ns)
        if ended and self.session.end_collection(ended):
            self._ended_early(self.session.message)

    def _ended_early(self, text: str) -> None:
        """The wand collection ended before its target: said in the log and the session
        file (``text`` gives the cause and the frames collected)."""
        self._log('warning', f'wand collection ended early: {text}')
        self.file.event(f'wand collection ended early: {text}')

    def event(self, text: str) -> None:
        """Record ``text`` in the session file of the calibration under way (if any)."""
        self.file.event(text)

    def stall_note(self, collect_timeout_s: float) -> str:
        """What the take records add to a stall of the wand collection ('' = nothing)."""
        note = self._takes.stall_note(self._last_stamp_ns)
        if not note:
            return ''
        snap = self.session.snapshot()
        return f'; {TAKES_TOPIC}: {note}' + (
            f': the collection ends at the frame target ({snap.wand_frames} of '
            f'{snap.wand_frames_target}) or after collect_timeout_s '
            f'({collect_timeout_s:g} s; 0 = never)'
            if not self._takes.known else ''
        )  # fmt: skip

    def on_take(self, text: str) -> None:
        """A take record (YAML, :data:`~mocap_calib.io.bags.TAKES_TOPIC`): where the
        recorded wand take ends."""
        try:
            r = TakeRecord.from_yaml(text, source=TAKES_TOPIC)
        except MocapCalibError as err:
            self._once('takes', f'{err}; the wand take ends at its frame target')
            return
        span = TakeSpan(r.name, r.first_frame, r.frame_count, r.first_stamp_ns, r.rate_hz)
        if warning := self._takes.add(span):
            self._once('takes', f'{TAKES_TOPIC}: {warning}')
        elif r.name == 'wand':
            self._log('info', f'{TAKES_TOPIC}: the wand take is frames {r.first_frame}..'
                      f'{r.first_frame + r.frame_count - 1}; the collection ends with it or at '
                      'the frame target')  # fmt: skip

    def on_recording_end(self) -> None:
        """The replay said it ended (``/mocap/replay/end``): see :meth:`end_of_recording`."""
        self.recording_ends += 1

    def end_of_recording(
        self, matched_taken: int, matcher_ends: int | None, matcher_sent: int | None
    ) -> None:
        """End a wand collection whose replayed recording ended, once its matched frames
        are all in (:func:`~mocap_calib.core.takes.recording_drained`: this node's count of
        ``/mocap/matched`` against the matcher's latest progress). Frames that have not
        come then never will: the collection ends with what it has (optimised, or failed
        naming what was short) instead of waiting for them."""
        if not self.session.collecting or self.recording_ends <= self._ends_at_start:
            return
        if not recording_drained(ends_heard=self.recording_ends,
                                 matched_taken=matched_taken,
                                 matcher_ends_taken=matcher_ends,
                                 matcher_matched_sent=matcher_sent):  # fmt: skip
            return
        if self.session.end_collection(self._takes.recording_ended(self._last_stamp_ns)):
            self._ended_early(self.session.message)

    # -- requests ------------------------------------------------------------------

    def start(
        self, mode: str, *, wand_length_mm: float, target_wand_frames: int, method: str
    ) -> tuple[bool, str]:
        """Start a calibration (the service's fields); (started, message)."""
        before = self.session.state
        mismatch = self._unit_mismatch()
        if (mode or self._default_mode) == 'refine' and not self.session.busy and mismatch:
            self._log('error', f'{mismatch} (not started)')
            return False, f'{mismatch} (not started)'
        try:
            self.session.start(mode or self._default_mode, wand_length_mm=wand_length_mm,
                               target_wand_frames=target_wand_frames, method=method)  # fmt: skip
        except MocapCalibError as err:
            return False, f'{err} (state {self.session.state.name.lower()})'
        self.calibration_id = time.strftime('%Y%m%dT%H%M%S')
        self._takes = TakeEnds('wand')  # the records of this calibration's recording only
        self._last_stamp_ns = None
        self._ends_at_start = self.recording_ends  # a replay that ended before does not count
        earlier = '.failed' if before == State.FAILED else '.abandoned'
        try:
            kept = self.file.begin(self.session.start_parameters(), earlier=earlier)
        except MocapCalibError as err:  # nothing could be kept: do not start
            self.session.cancel()
            self._log('error', f'{err} (not started)')
            return False, f'{err} (not started)'
        if kept is not None:  # a failed session, or an earlier process's not resumed
            self._log('warning', f'{self.log_path}: earlier session kept as {kept}')
        self.running = True
        message = f'started {self.session.mode}: {self.session.message}'
        self._log('info', message)
        return True, message

    def cancel(self) -> tuple[bool, str]:
        """Cancel the calibration under way; (cancelled, message)."""
        try:
            self.session.cancel()
        except MocapCalibError as err:
            return False, str(err)
        self.file.end('.cancelled')  # a cancelled session is not resumed
        self._restore_previous('cancelled')
        return True, 'cancelled'

    def _restore_previous(self, why: str) -> None:
        """Put the previous calibration back on /mocap/rig (the initial rig replaced it)."""
        if self.previous is not None:
            self._publish(self.previous, True, f'previous calibration ({why})')

    # -- work ----------------------------------------------------------------------

    def work(self, now_s: float, collect_timeout_s: float) -> None:
        """Run what is due (``now_s``: a monotonic clock): end a wand collection that
        passed ``collect_timeout_s`` (0 = never), then the session's step and its files."""
        s = self.session
        if not s.collecting:
            self.collect_since_s = None
        elif self.collect_since_s is None:
            self.collect_since_s = self.last_wand_s = now_s
        elif collect_timeout_s and now_s - self.collect_since_s >= collect_timeout_s:
            if s.end_collection(f'collect_timeout_s ({collect_timeout_s:g} s) passed'):
                self._ended_early(s.message)
        out = s.step()
        if out.kind == 'initial':
            self._log('info', out.message)  # 'static frame calibrated: ...'
            assert out.rig is not None
            self._publish(out.rig, False, 'static (initial) calibration')
        elif out.kind in ('done', 'candidate'):
            self._log('info', out.message)
            self._write(out)
        elif out.kind == 'failed':
            self._log('error', out.message)
        if out.failed and self.running:
            self.file.event(f'calibration failed: {s.message}')  # why, beside what was collected
            self.running = False
            self._restore_previous('the new one failed: ' + s.message)

    def _write(self, out: StepOutcome) -> None:
        """Publish a calibration that passed its gates (one generation of the store, then
        the rig, then its report), or keep one that failed them as the candidate."""
        s, result, done = self.session, out.result, out.kind == 'done'
        assert result is not None and out.rig is not None  # a 'done' or 'candidate' step
        provenance = {
            'source': 'live', 'mode': s.mode, 'wand_frames': s.snapshot().wand_frames,
            'session': str(self.log_path.relative_to(self.out_dir.resolve())),
        }  # fmt: skip
        world = self._world_frame()
        static = s.static_samples()  # None: no static object (wand-only, or its refinement)
        extra = {
            'calibration_id': self.calibration_id,
            'gates': s.gates.summary() if s.gates else 'static only',
            'static_samples': None if static is None else {
                'uv_px': static.uv_px.tolist(), 'mask': static.mask.tolist()},
        }  # fmt: skip
        # One generation: the calibration, its camera files, errors.json and the session
        # file (every observation it used) become current together, the history entry.
        published = publish_result(
            self.out_dir, result, inputs=provenance, frame=s.obj, store=self.store,
            extra=extra, wand_length_mm=s.wand_length_mm, report='none' if done else 'draw',
            input_files=[self.log_path] if done and self.log_path.is_file() else [],
            warn=lambda text: self._log('warning', text), world_frame=world,
        )  # fmt: skip
        if not done:
            return
        self.previous, self.running = out.rig, False
        path = published.calibration
        self._previous_unit = (result.length_unit, path)  # what a later refine starts from
        self._publish(out.rig, True, f'{result.method} calibration, written to {path}')
        # The report (seconds of plotting) after the rig is out, before the 'published'
        # status (which ends a demo); it joins the generation just published.
        try:
            drawn = s.obj if world is None or world.get('kind') != 'camera' else None
            report = write_report(self.out_dir, result, wand_length_mm=s.wand_length_mm,
                                  frame=drawn, world_frame=world)  # fmt: skip
            self._log('info', f'report -> {report}')
        except Exception as err:  # a report is no reason to lose the calibration
            self._log('warning', f'calibration report not written: {err}')
        s.mark_published(out.rig)
        self.file.end('.done')
        self._log('info', f'published {result.method} calibration -> {path}')

    def _world_frame(self) -> dict[str, Any] | None:
        """The ``world_frame`` entry of this calibration: the wand-only rig's, or a refined
        rig's previous entry with how the refinement kept it (None: the static object's)."""
        s, previous = self.session, self._current_world
        if s.world_frame is None:
            return previous if s.mode == 'refine' else None
        if s.mode == 'refine' and previous is not None:
            return {**previous, 'refined': s.world_frame['description']}
        return dict(s.world_frame)
