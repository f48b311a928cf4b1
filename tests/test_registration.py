"""Registration: the homography from four reference points, and frames sampled onto a grid."""

import numpy as np
import pytest

from laserfold.hw.interfaces import Frame
from laserfold.hw.registration import Registration
from laserfold.planner.profiles import CameraProfile

# a camera looking at the sheet from the side: a real perspective, not an affine map
KNOWN_H = np.array([[1.10, 0.08, 12.0], [-0.05, -0.95, 118.0], [0.0008, -0.0011, 1.0]])


def project(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    p = np.column_stack([points, np.ones(len(points))]) @ h.T
    return p[:, :2] / p[:, 2:]


def frame_of(values: np.ndarray, valid: np.ndarray | None = None) -> Frame:
    valid = np.ones(values.shape, bool) if valid is None else valid
    return Frame(timestamp_s=0.0, celsius=values.astype(np.float32), valid=valid, index=0)


def test_known_homography_is_recovered() -> None:
    mm = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]])
    reg = Registration(mm, project(KNOWN_H, mm))
    np.testing.assert_allclose(reg.mm_to_px_matrix / reg.mm_to_px_matrix[2, 2], KNOWN_H, atol=1e-6)
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 100, (200, 2))
    np.testing.assert_allclose(reg.mm_to_px(points), project(KNOWN_H, points), atol=1e-6)
    np.testing.assert_allclose(reg.px_to_mm(reg.mm_to_px(points)), points, atol=1e-9)


def test_profile_reference_points_map_onto_each_other() -> None:
    profile = CameraProfile()
    reg = Registration(profile.reference_mm, profile.reference_px)
    np.testing.assert_allclose(reg.mm_to_px(profile.reference_mm), profile.reference_px, atol=1e-9)
    # default view: 110 mm over 140 px across, over 100 px down (seen obliquely); y flips
    assert reg.mm_per_px((55.0, 55.0)) == pytest.approx(110 / 100)
    assert reg.mm_to_px([[0.0, 110.0]])[0] == pytest.approx([10.0, 10.0])


@pytest.mark.parametrize(
    "points, problem",
    [
        ([[0, 0], [1, 0], [2, 0], [0, 1]], "on one line"),
        ([[0, 0], [1, 0], [1, 1]], "four finite"),
        ([[0, 0], [1, 0], [1, float("nan")], [0, 1]], "four finite"),
    ],
)
def test_degenerate_reference_points_are_refused(points: list, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        Registration(points, [[10, 10], [150, 10], [150, 110], [10, 110]])


def test_affine_field_is_sampled_exactly_at_cell_centres() -> None:
    # with an affine view a field linear in mm is linear in pixels: cell averages are exact
    profile = CameraProfile()
    reg = Registration(profile.reference_mm, profile.reference_px)
    v, u = np.mgrid[0:120, 0:160]
    mm = reg.px_to_mm(np.column_stack([u.ravel(), v.ravel()]))
    image = (30.0 + 0.5 * mm[:, 0] + 0.2 * mm[:, 1]).reshape(120, 160)
    origin, cell, shape = (5.0, 7.0), 2.0, (40, 45)
    field, mask = reg.sample_to_grid(frame_of(image), origin, cell, shape)
    assert mask.all()
    jj, ii = np.mgrid[0 : shape[0], 0 : shape[1]]
    xc, yc = origin[0] + (ii + 0.5) * cell, origin[1] + (jj + 0.5) * cell
    np.testing.assert_allclose(field, 30.0 + 0.5 * xc + 0.2 * yc, atol=2e-3)


def test_perspective_field_and_fine_grid() -> None:
    mm = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]])
    reg = Registration(mm, project(KNOWN_H, mm))
    v, u = np.mgrid[0:140, 0:180]
    at = reg.px_to_mm(np.column_stack([u.ravel(), v.ravel()]))
    image = (25.0 + 40.0 * np.exp(-((at[:, 0] - 50) ** 2 + (at[:, 1] - 40) ** 2) / 400)).reshape(
        140, 180
    )
    for cell, shape in ((2.0, (50, 50)), (0.4, (250, 250))):
        field, mask = reg.sample_to_grid(frame_of(image), (0.0, 0.0), cell, shape)
        assert mask.all()
        jj, ii = np.mgrid[0 : shape[0], 0 : shape[1]]
        xc, yc = (ii + 0.5) * cell, (jj + 0.5) * cell
        truth = 25.0 + 40.0 * np.exp(-((xc - 50) ** 2 + (yc - 40) ** 2) / 400)
        assert np.max(np.abs(field - truth)) < 0.25


def test_invalid_pixels_and_cells_outside_the_image_are_nan() -> None:
    profile = CameraProfile()
    reg = Registration(profile.reference_mm, profile.reference_px)
    image = np.full((120, 160), 40.0)
    valid = np.ones_like(image, bool)
    valid[50:70, 70:90] = False  # a saturated spot near the sheet's centre
    image[~valid] = 150.0
    # the grid reaches past the image on the left (x < -7.9 mm is outside)
    field, mask = reg.sample_to_grid(frame_of(image, valid), (-20.0, 0.0), 2.0, (55, 65))
    assert np.isnan(field[:, 0]).all() and not mask[:, 0].any()
    centre = reg.px_to_mm([[80.0, 60.0]])[0]
    i, j = int((centre[0] + 20.0) // 2.0), int(centre[1] // 2.0)
    assert not mask[j, i] and np.isnan(field[j, i])
    assert np.allclose(field[mask], 40.0)  # saturated readings never leak into valid cells


def test_sampler_is_cached_per_grid() -> None:
    profile = CameraProfile()
    reg = Registration(profile.reference_mm, profile.reference_px)
    a = reg.sampler((120, 160), (0.0, 0.0), 2.2, (50, 50))
    assert reg.sampler((120, 160), (0.0, 0.0), 2.2, (50, 50)) is a
    assert reg.sampler((120, 160), (0.0, 0.0), 2.0, (50, 50)) is not a
    with pytest.raises(ValueError, match="positive"):
        reg.sampler((120, 160), (0.0, 0.0), 0.0, (50, 50))
