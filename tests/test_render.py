"""`lerobot-lhi render`: a stereo MP4 + PNG of an oracle episode."""

import av
import cv2

from lerobot_lhi.cli import main as cli_main


def test_render_writes_stereo_mp4_and_png(tmp_path):
    out = tmp_path / "ep.mp4"
    cli_main(
        ["render", f"--output={out}", "--seed=1", "--size=64", "--reference_images=true", "--lighting=night"]
    )
    png = cv2.imread(str(out.with_suffix(".png")))
    assert png.shape == (128, 128, 3)  # (left | right) over (left_ref | right_ref)
    with av.open(str(out)) as c:
        stream = c.streams.video[0]
        assert (stream.width, stream.height) == (128, 128)
        assert sum(1 for _ in c.decode(stream)) > 30
