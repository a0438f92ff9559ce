"""MP4 camera streams through PyAV: stream facts, decoding an episode's frames, encoding frames.

An episode's frame ``i`` is the video frame shown at ``from_timestamp + i / fps``; decoding seeks
to ``from_timestamp`` and matches each decoded frame to its slot by its presentation time, so a
stream with missing frames or another frame rate is reported, never silently shifted.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np

from isp.errors import DatasetError

#: a frame is taken for slot i when its time is within this fraction of a frame period of the slot
TIME_TOLERANCE = 0.25


@dataclass(frozen=True)
class StreamInfo:
    codec: str
    width: int
    height: int
    pix_fmt: str | None
    fps: float | None
    frames: int | None  # as the container states it (0 or None when unknown)


def decodable(codec: str) -> bool:
    """Whether this PyAV build has a decoder for ``codec``."""
    try:
        av.codec.Codec(codec, "r")
    except (av.error.FFmpegError, ValueError, KeyError):
        return False
    return True


def _open(path: Path, where: str):
    if not path.is_file():
        raise DatasetError(f"{where}: missing video file")
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise DatasetError(f"{where}: not a readable video ({exc})") from None
    if not container.streams.video:
        container.close()
        raise DatasetError(f"{where}: holds no video stream")
    return container


def stream_info(path: Path, where: str) -> StreamInfo:
    """Codec, size and frame rate of the first video stream of ``path``."""
    with _open(path, where) as container:
        stream = container.streams.video[0]
        if stream.codec_context is None:
            raise DatasetError(f"{where}: unknown codec: this PyAV build cannot identify or decode the video stream")
        rate = stream.average_rate or stream.guessed_rate
        return StreamInfo(
            stream.codec_context.codec.canonical_name,
            stream.codec_context.width,
            stream.codec_context.height,
            stream.codec_context.pix_fmt,
            float(rate) if rate else None,
            int(stream.frames or 0) or None,
        )


def decode_span(path: Path, where: str, start: float, n_frames: int, fps: float) -> tuple[np.ndarray, list[str]]:
    """Frames ``start + i / fps`` for ``i < n_frames`` -> ((k, H, W, 3) uint8 RGB, problems).

    ``k < n_frames`` (with a problem) when the video ends early or a frame is missing; frames past
    the span are not decoded.
    """
    problems: list[str] = []
    frames: list[np.ndarray] = []
    period = 1.0 / fps
    with _open(path, where) as container:
        stream = container.streams.video[0]
        if stream.codec_context is None:
            raise DatasetError(f"{where}: unknown codec: this PyAV build cannot identify or decode the video stream")
        stream.thread_type = "AUTO"
        codec = stream.codec_context.codec.canonical_name
        if not decodable(codec):
            raise DatasetError(f"{where}: unknown codec {codec!r}: this PyAV build has no decoder for it")
        if start > 0:
            container.seek(int(start / stream.time_base), stream=stream, backward=True, any_frame=False)
        try:
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                slot = (float(frame.pts * stream.time_base) - start) / period
                if slot < -TIME_TOLERANCE:
                    continue  # before the span (decoded from the key frame before it)
                if slot > len(frames) + TIME_TOLERANCE:
                    problems.append(
                        f"{where}: frame {len(frames)} of the span from t={start:.4f}s missing (next frame at "
                        f"t={float(frame.pts * stream.time_base):.4f}s; fps {fps:g})"
                    )
                    break
                if abs(slot - len(frames)) > TIME_TOLERANCE:
                    continue  # a duplicate time stamp of the slot already filled
                frames.append(frame.to_ndarray(format="rgb24"))
                if len(frames) == n_frames:
                    break
        except av.error.FFmpegError as exc:
            problems.append(
                f"{where}: decoding failed after {len(frames)} frames of the span from t={start:.4f}s ({exc})"
            )
    if len(frames) < n_frames and not problems:
        problems.append(
            f"{where}: video shorter than its frames: {len(frames)} frames from t={start:.4f}s, the episode has {n_frames}"
        )
    shape = frames[0].shape if frames else (0, 0, 3)
    return (np.stack(frames) if frames else np.zeros((0, *shape), np.uint8)), problems


def encode(path: Path, frames: list[np.ndarray], fps: int, codec: str, crf: int | None, gop: int | None) -> StreamInfo:
    """Write (H, W, 3) uint8 RGB frames (all of equal size) as one MP4 stream; returns its facts."""
    path.parent.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration to stderr otherwise; errors only
    height, width = frames[0].shape[:2]
    options = {}
    if crf is not None:
        options["crf"] = str(crf)
    if gop is not None:
        options["g"] = str(gop)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps, options=options)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for image in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return stream_info(path, str(path))
