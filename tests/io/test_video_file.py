"""Videos: H.264 writing (codec, frame count, determinism, odd sizes, fidelity), reading,
and clear errors for bad files and bad frames."""

from __future__ import annotations

import os

import av
import cv2
import numpy as np
import pytest

from facemanifold.errors import FileFormatError, InputError
from facemanifold.io.video import iter_video, probe_video, read_video, video_info, write_video


def _frames(n: int = 6, size=(64, 48)) -> list[np.ndarray]:
    """Smooth, moving, coloured frames (what a codec sees in a render)."""
    W, H = size
    y, x = np.mgrid[0:H, 0:W].astype(float)
    out = []
    for i in range(n):
        b = 128 + 100 * np.sin((x + 3 * i) / 9.0)
        g = 128 + 90 * np.cos((y - 2 * i) / 7.0)
        r = 40 + 2 * x + 10 * i
        out.append(np.clip(np.dstack([b, g, r]), 0, 255).astype(np.uint8))
    return out


def _psnr(a, b) -> float:
    return float(10 * np.log10(255 ** 2 / np.mean((np.asarray(a, float) - b) ** 2)))


def _decode_pyav(path) -> tuple[str, int, tuple[int, int]]:
    with av.open(str(path)) as c:
        st = c.streams.video[0]
        n = sum(1 for _ in c.decode(st))
        return st.codec_context.name, n, (st.codec_context.width, st.codec_context.height)


def test_write_is_h264_with_every_frame_and_reads_back(tmp_path):
    frames = _frames(12)
    assert write_video(tmp_path / "v.mp4", frames, fps=10) == 12
    assert _decode_pyav(tmp_path / "v.mp4") == ("h264", 12, (64, 48))
    with av.open(str(tmp_path / "v.mp4")) as c:
        cc = c.streams.video[0].codec_context
        assert cc.pix_fmt == "yuv420p"
    arr, info = read_video(tmp_path / "v.mp4")
    assert arr.shape == (12, 48, 64, 3) and info.n_frames == 12 and info.fps == pytest.approx(10)
    assert video_info(tmp_path / "v.mp4").n_frames == 12
    first, fps = probe_video(tmp_path / "v.mp4")
    assert first.shape == (48, 64, 3) and fps == pytest.approx(10)
    # close to what 4:2:0 can hold at best (the frames' own BT.601 I420 round trip)
    best = np.array([cv2.cvtColor(cv2.cvtColor(f, cv2.COLOR_BGR2YUV_I420), cv2.COLOR_YUV2BGR_I420)
                     for f in frames])
    with av.open(str(tmp_path / "v.mp4")) as c:
        exact = np.array([cv2.cvtColor(f.to_ndarray(format="yuv420p"), cv2.COLOR_YUV2BGR_I420)
                          for f in c.decode(video=0)])
    assert _psnr(exact, best) > 40
    # and OpenCV's reader sees the frames up to its own YUV -> BGR conversion
    assert _psnr(arr, np.array(frames)) > 32 and abs(np.mean(arr - np.array(frames, float))) < 1.5
    # the frame paths the renderer passes are read with OpenCV
    for i, f in enumerate(frames[:3]):
        cv2.imwrite(str(tmp_path / f"{i}.png"), f)
    assert write_video(tmp_path / "p.mp4", [tmp_path / f"{i}.png" for i in range(3)], fps=25) == 3


def test_same_frames_give_the_same_bytes_and_crf_sets_the_size(tmp_path):
    frames = _frames(10, (96, 64))
    write_video(tmp_path / "a.mp4", frames, fps=25)
    write_video(tmp_path / "b.mp4", iter(frames), fps=25)
    assert (tmp_path / "a.mp4").read_bytes() == (tmp_path / "b.mp4").read_bytes()
    write_video(tmp_path / "c.mp4", frames, fps=25, crf=35)
    assert (tmp_path / "c.mp4").stat().st_size < (tmp_path / "a.mp4").stat().st_size
    lossy = read_video(tmp_path / "c.mp4")[0].astype(float) - np.array(frames)
    fine = read_video(tmp_path / "a.mp4")[0].astype(float) - np.array(frames)
    assert np.mean(lossy ** 2) > np.mean(fine ** 2)


def test_odd_sizes_are_refused_or_padded(tmp_path):
    odd = [np.full((47, 63, 3), 90, np.uint8)] * 2
    with pytest.raises(InputError, match="even width and height, got 63x47"):
        write_video(tmp_path / "o.mp4", odd, fps=25)
    assert not (tmp_path / "o.mp4").exists()
    assert write_video(tmp_path / "o.mp4", odd, fps=25, pad_odd=True) == 2
    arr, info = read_video(tmp_path / "o.mp4")
    assert (info.width, info.height) == (64, 48)
    assert np.abs(arr.astype(int) - 90).max() <= 2  # the padding repeats the last column/row


def test_bad_frames_and_settings_leave_nothing(tmp_path):
    frames = _frames(2)
    with pytest.raises(InputError, match="frame 1"):
        write_video(tmp_path / "w.mp4", [frames[0], np.zeros((10, 10, 3), np.uint8)], fps=10)
    with pytest.raises(InputError, match="no frames"):
        write_video(tmp_path / "w.mp4", [], fps=10)
    with pytest.raises(InputError, match="uint8"):
        write_video(tmp_path / "w.mp4", [frames[0].astype(float)], fps=10)
    with pytest.raises(InputError, match="fps"):
        write_video(tmp_path / "w.mp4", frames, fps=0)
    with pytest.raises(InputError, match="crf"):
        write_video(tmp_path / "w.mp4", frames, fps=10, crf=52)
    with pytest.raises(FileFormatError, match="cannot read frame image"):
        write_video(tmp_path / "w.mp4", [tmp_path / "none.png"], fps=10)

    def dying():
        yield frames[0]
        raise RuntimeError("renderer died")

    (tmp_path / "w.mp4").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="renderer died"):
        write_video(tmp_path / "w.mp4", dying(), fps=10)
    assert (tmp_path / "w.mp4").read_bytes() == b"old"  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.mp4"]  # no temporary left


def test_a_writer_that_loses_frames_fails(tmp_path, monkeypatch):
    """The written file is decoded again: a short file is an error, not a silent success."""
    from facemanifold.io import video

    real = video._H264Writer.write
    calls = []

    def drop_every_other(self, img):
        calls.append(1)
        if len(calls) % 2:
            real(self, img)

    monkeypatch.setattr(video._H264Writer, "write", drop_every_other)
    with pytest.raises(FileFormatError, match="wrote 6 frames .* decodes as 3 frames"):
        write_video(tmp_path / "v.mp4", _frames(6), fps=10)
    assert not (tmp_path / "v.mp4").exists()


def test_reader_errors(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_video(tmp_path / "none.mp4")
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(FileFormatError, match="empty"):
        read_video(tmp_path / "empty.mp4")
    (tmp_path / "junk.mp4").write_bytes(os.urandom(2048))
    with pytest.raises(FileFormatError, match="junk.mp4"):
        read_video(tmp_path / "junk.mp4")
    with pytest.raises(FileFormatError, match="not a file"):
        list(iter_video(tmp_path))
