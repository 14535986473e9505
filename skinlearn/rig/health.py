"""The health of a rig's two streams: gaps, resets and silence, counted in one place.

Every loop that reads a rig feeds each frame it takes to one :class:`StreamHealth` and asks it
how long each stream has been silent; the counts end up in the session's summary.

- skin board: a frame whose u16 ``seq`` skips ahead lost ``(seq − last − 1) mod 2¹⁶`` frames;
  a device clock that steps *back* by less than half its u32 range is a board reset (a wrap of
  the µs clock steps back by almost the whole range and is not);
- motion capture: a frame number that is not the last one + 1 is a gap; a frame in which the
  base or the tip body is not tracked counts as tracking lost;
- silence: host nanoseconds since the newest frame of each stream (from the session's start
  before the first frame); the longest skin silence seen is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

from skinlearn.frames import U32, MocapFrame, SkinFrame


@dataclass
class StreamHealth:
    """Counts of one session's streams. ``start(t_ns)`` before the first frame."""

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

    def start(self, t_ns: int) -> None:
        """Silence is counted from ``t_ns`` until the first frame of each stream."""
        self.last_skin_ns = max(self.last_skin_ns, t_ns)
        self.last_mocap_ns = max(self.last_mocap_ns, t_ns)

    def skin(self, f: SkinFrame) -> None:
        if self.last_skin_seq >= 0:
            back = (self._last_device_us - f.device_time_us) % U32
            if 0 < back < U32 // 2:  # the device clock went backwards, not a wrap: a reset
                self.skin_resets += 1
            else:
                self.skin_lost += (f.seq - self.last_skin_seq - 1) % (1 << 16)
        self.last_skin_seq, self._last_device_us = f.seq, f.device_time_us
        self.last_skin_ns = max(self.last_skin_ns, f.host_time_ns)
        self.skin_frames += 1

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
