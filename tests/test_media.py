"""Videos: H.264 mp4s written atomically (tr_forest.reporting.viz.write_mp4) and the start-up check of the video packages
(tr_forest.reporting.media.require_video_support)."""

import sys

import imageio_ffmpeg
import numpy as np
import pytest

from tr_forest.reporting.media import require_video_support
from tr_forest.reporting.viz import write_mp4


def frames(n=12, h=61, w=81):
    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    return [np.roll(base, 3 * i, axis=1) for i in range(n)]


def read_meta(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    n = sum(1 for _ in reader)
    return meta, n


def test_mp4_is_h264_yuv420p_with_even_size(tmp_path):
    path = write_mp4(frames(), tmp_path / "v.mp4", fps=10)
    assert path == tmp_path / "v.mp4"
    meta, n = read_meta(path)
    assert meta["codec"].startswith("h264") and "yuv420p" in meta["pix_fmt"]
    assert meta["size"] == (80, 60)  # 81 x 61 cropped to even sizes
    assert meta["fps"] == 10.0 and n == 12
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]  # no temporary file left


class FailingFrames(list):
    """Frames whose iteration fails after ``ok`` frames, as a crash mid-video would."""

    def __init__(self, items, ok):
        super().__init__(items)
        self.ok = ok

    def __iter__(self):
        for i, f in enumerate(list.__iter__(self)):
            if i == self.ok:
                raise RuntimeError("renderer died")
            yield f


def test_a_failure_mid_video_leaves_the_previous_file_and_no_partial_one(tmp_path):
    with pytest.raises(RuntimeError, match="renderer died"):
        write_mp4(FailingFrames(frames(), ok=5), tmp_path / "new.mp4", fps=10)
    assert list(tmp_path.iterdir()) == []
    write_mp4(frames(n=4), tmp_path / "v.mp4", fps=10)
    with pytest.raises(RuntimeError, match="renderer died"):
        write_mp4(FailingFrames(frames(), ok=8), tmp_path / "v.mp4", fps=10)
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]
    assert read_meta(tmp_path / "v.mp4")[1] == 4  # the earlier video, whole


def test_bad_frames_and_fps_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"^fps must be a finite number > 0.0, got 0.0$"):
        write_mp4(frames(), tmp_path / "v.mp4", fps=0)
    with pytest.raises(ValueError, match="^frames must hold at least one"):
        write_mp4([], tmp_path / "v.mp4", fps=10)
    with pytest.raises(ValueError, match=r"^frames must be \(H, W, 3\) RGB arrays .* got frames\[0\] of shape \(4, 4\)$"):
        write_mp4([np.zeros((4, 4), np.uint8)], tmp_path / "v.mp4", fps=10)
    bad = frames(n=3) + [np.zeros((10, 10, 3), np.uint8)]
    with pytest.raises(ValueError, match=r"got frames\[3\] of shape \(10, 10, 3\), dtype uint8$"):
        write_mp4(bad, tmp_path / "v.mp4", fps=10)
    assert list(tmp_path.iterdir()) == []


def _hide(monkeypatch, *modules):
    """Make ``import <module>`` fail as on an install without it (None in sys.modules: ImportError)."""
    for module in modules:
        monkeypatch.setitem(sys.modules, module, None)


def test_video_support_check_names_the_option_when_moviepy_is_missing(monkeypatch):
    _hide(monkeypatch, "moviepy")
    with pytest.raises(ImportError) as err:
        require_video_support(True)
    assert str(err.value) == ("logger.video turns videos on, and they need moviepy (for wandb.Video (the videos in "
                              "wandb)): install it (pip install -e . ; tr-forest depends on both) or turn "
                              "logger.video off")
    require_video_support(False)  # videos off: nothing needed
    require_video_support(True, wandb=False)  # mp4 files only: moviepy not needed


def test_video_support_check_without_imageio_ffmpeg(monkeypatch):
    _hide(monkeypatch, "imageio_ffmpeg", "moviepy")
    with pytest.raises(ImportError, match=r"^rollout.video_episodes turns videos on, and they need imageio-ffmpeg "
                                          r"\(for the mp4 files \(tr_forest.reporting.viz.write_mp4\)\)"):
        require_video_support(True, option="rollout.video_episodes", wandb=False)


def test_video_support_passes_with_the_packages_installed():
    require_video_support(True)
