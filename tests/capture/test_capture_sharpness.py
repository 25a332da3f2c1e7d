import cv2
import numpy as np
import pytest

from heritage3d.capture.sharpness import log_kernel, roi_square, sharpness
from heritage3d.synth.video import motion_blur


def _texture(h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 256, (h // 4, w // 4), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    return img


def test_log_kernel_is_zero_sum_and_centre_negative():
    k = log_kernel(3, 0.5)
    assert k.shape == (3, 3)
    assert abs(float(k.sum())) < 1e-6
    assert k[1, 1] < 0 and np.all(np.delete(k.ravel(), 4) > 0)
    np.testing.assert_allclose(k, k.T, atol=1e-7)


def test_flat_image_has_zero_sharpness():
    assert sharpness(np.full((100, 120), 128, np.uint8)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("blur", ["gaussian", "motion"])
def test_blurred_copy_ranks_below_original(blur):
    img = _texture()
    if blur == "gaussian":
        soft = cv2.GaussianBlur(img, (0, 0), 1.5)
    else:
        soft = motion_blur(np.dstack([img] * 3), 9, 30.0)[..., 0]
    assert sharpness(soft) < 0.5 * sharpness(img)
    # also on the statue's region of interest
    box = (100, 60, 180, 220)
    assert sharpness(soft, box) < 0.5 * sharpness(img, box)


def test_roi_square_is_inside_the_image_with_the_box_largest_side():
    assert roi_square(None, 320, 240) == (0, 0, 320, 240)
    x0, y0, x1, y1 = roi_square((10, 20, 50, 120), 320, 240)  # 40 x 100 box near the left edge
    assert (x1 - x0, y1 - y0) == (100, 100)
    assert x0 == 0 and y0 == 20
    x0, y0, x1, y1 = roi_square((0, 0, 300, 240), 320, 240)  # side larger than the height: clipped
    assert (x0, y0, x1, y1) == (0, 0, 300, 240)
