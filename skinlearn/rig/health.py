"""The health of a rig's two streams: gaps, resets and silence, counted in one place.

One :class:`StreamHealth` counts what a rig delivers: every :class:`~skinlearn.rig.base.Rig`
feeds its own (``rig.health``) with each frame :meth:`~skinlearn.rig.base.Rig.read_skin` and
:meth:`~skinlearn.rig.base.Rig.read_mocap` return, the session engine reads it for its stream
checks and summary, and the serial skin link keeps one of the frames it receives (what
``skinlearn doctor`` reports).

- skin board: for consecutive frames with seq step ``ds = (seq − last) mod 2¹⁶`` and
  device-time step ``dt`` (signed u32 difference, µs), a **reset** if ``ds == 0`` or
  ``ds ≥ 2¹⁵`` (the sequence repeated or went back), if ``dt < 0`` (the device clock went
  back), or if ``dt`` exceeds the host-clock step by more than 1 s + 1 % (a reboot hidden by
  the u32 wrap); else ``ds − 1`` frames were **lost** (a gap);
- motion capture: a frame number that is not the last one + 1 is a gap; a frame in which the
  base or the tip body is not tracked counts as tracking lost;
- silence: host nanoseconds since the newest frame of each stream (from :meth:`start` before
  the first frame); the longest skin silence seen is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

from skinlearn.frames import U32, MocapFrame

RESET_CLOCK_LEAD_US = 1_000_000
"""A device clock that runs ahead of the host's by more than this (plus 1 %), in µs, between
two frames means the board rebooted and its clock wrapped meanwhile."""


@dataclass
class StreamHealth:
    """Counts of a rig's streams. ``start(t_ns)`` before the first frame counts silence."""

    skin_frames: int = 0
    skin_lost: int = 0
    skin_resets: int = 0
    mocap_frames: int = 0
    mocap_gaps: int = 0
    mocap_tracking_lost: int = 0
    max_skin_silence_ns: int = 0
    last_skin_seq: int = -1
    last_mocap_frame: int = -1
    last_skin_ns: int = 0
    last_mocap_ns: int = 0
    _last_device_us: int = -1
    _last_skin_host_ns: int = 0  # the newest frame's own receipt time (``start`` aside)

    def start(self, t_ns: int) -> None:
        """Silence is counted from ``t_ns`` until the first frame of each stream."""
        self.last_skin_ns = max(self.last_skin_ns, t_ns)
        self.last_mocap_ns = max(self.last_mocap_ns, t_ns)

    def skin(self, seq: int, device_time_us: int, host_time_ns: int) -> str:
        """Account for one skin frame; returns ``"first"``, ``"ok"``, ``"gap"`` or ``"reset"``."""
        last_seq, last_us, last_ns = (
            self.last_skin_seq,
            self._last_device_us,
            self._last_skin_host_ns,
        )
        self.last_skin_seq, self._last_device_us = seq, device_time_us
        self._last_skin_host_ns = host_time_ns
        self.last_skin_ns = max(self.last_skin_ns, host_time_ns)
        self.skin_frames += 1
        if last_seq < 0:
            return "first"
        ds = (seq - last_seq) % 0x10000
        dt = (device_time_us - last_us) % U32
        if dt >= U32 // 2:
            dt -= U32
        host_dt_us = (host_time_ns - last_ns) // 1000
        if (
            ds == 0
            or ds >= 0x8000
            or dt < 0
            or dt > host_dt_us + host_dt_us // 100 + RESET_CLOCK_LEAD_US
        ):
            self.skin_resets += 1
            return "reset"
        if ds > 1:
            self.skin_lost += ds - 1
            return "gap"
        return "ok"

    def mocap(self, m: MocapFrame, tracked: bool) -> None:
        if self.last_mocap_frame >= 0 and m.frame_number != self.last_mocap_frame + 1:
            self.mocap_gaps += 1
        self.last_mocap_frame = m.frame_number
        self.last_mocap_ns = max(self.last_mocap_ns, m.host_time_ns)
        self.mocap_frames += 1
        if not tracked:
            self.mocap_tracking_lost += 1

    def skin_silence_ns(self, now_ns: int) -> int:
        """How long the skin board has been silent at ``now_ns`` (and keep the longest)."""
        silent = now_ns - self.last_skin_ns
        if silent > self.max_skin_silence_ns:
            self.max_skin_silence_ns = silent
        return silent

    def mocap_silence_ns(self, now_ns: int) -> int:
        return now_ns - self.last_mocap_ns
