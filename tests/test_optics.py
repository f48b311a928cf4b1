"""The camera's optics as linear operators: footprint means, the lens blur, and a model field
measured on a grid exactly as a rendered frame registered onto that grid."""

import numpy as np
import pytest

from laserfold.hw.interfaces import Frame
from laserfold.hw.optics import CameraOptics
from laserfold.hw.registration import Registration
from laserfold.planner.profiles import CameraProfile

PROFILE = CameraProfile()
OBLIQUE = CameraProfile(reference_px=((20.0, 112.0), (140.0, 112.0), (122.0, 14.0), (38.0, 14.0)))
AMBIENT = 25.0


def optics_of(profile: CameraProfile, psf_px: float = 0.5) -> CameraOptics:
    registration = Registration(profile.reference_mm, profile.reference_px)
    w, h = profile.resolution_px
    return CameraOptics(registration, (h, w), psf_px)


def test_a_uniform_sheet_is_seen_uniform_and_the_table_at_ambient() -> None:
    optics = optics_of(PROFILE, psf_px=0.0)
    field = np.full((160, 200), 65.0)  # 40 x 50 mm at 0.25 mm from (20, 30)
    image = optics.image(field, (20.0, 30.0), 0.25, AMBIENT)
    registration = optics.registration
    inside = registration.mm_to_px([[40.0, 50.0]])[0].round().astype(int)
    outside = registration.mm_to_px([[90.0, 90.0]])[0].round().astype(int)
    assert image[inside[1], inside[0]] == pytest.approx(65.0, abs=1e-4)
    assert image[outside[1], outside[0]] == pytest.approx(AMBIENT, abs=1e-6)


@pytest.mark.parametrize("profile", [PROFILE, OBLIQUE], ids=["default", "oblique"])
def test_a_line_narrower_than_a_pixel_is_averaged_not_hit_or_missed(
    profile: CameraProfile,
) -> None:
    """A hot line one 0.25 mm cell wide: a point-sampling camera sees it at full height or
    not at all depending on where the pixel centres fall; a footprint mean sees its heat
    spread over the pixel, the same wherever the line lies, and keeps its energy."""
    optics = optics_of(profile, psf_px=0.0)
    cell = 0.25
    peaks, energies = [], []
    for row in range(200, 204):  # the line moved in quarter-pixel steps
        field = np.full((440, 440), AMBIENT)
        field[row, 100:340] = AMBIENT + 100.0
        image = optics.image(field, (0.0, 0.0), cell, AMBIENT)
        peaks.append(float(image.max()) - AMBIENT)
        # per unit length of line: pixel columns over its middle, rows summed, in mm
        centre = optics.registration.mm_to_px([[55.0, (row + 0.5) * cell]])[0]
        u, v = int(round(centre[0])), int(round(centre[1]))
        column = image[v - 4 : v + 5, u] - AMBIENT
        mm_per_px = optics.registration.mm_per_px((55.0, (row + 0.5) * cell))
        energies.append(float(column.sum()) * mm_per_px)
    assert max(peaks) < 60.0  # far below the line's 100 K
    assert max(peaks) - min(peaks) < 0.3 * max(peaks)
    # 100 K over 0.25 mm is 25 K·mm per mm of line, whatever the pixels make of it
    assert energies == pytest.approx([25.0] * 4, rel=0.08)


def test_the_blur_matrix_is_the_blur() -> None:
    optics = optics_of(PROFILE, psf_px=0.7)
    rng = np.random.default_rng(2)
    image = rng.normal(0.0, 1.0, (120, 160)).astype(np.float32)
    direct = optics.blur(image)
    as_matrix = (optics.blur_matrix() @ image.ravel().astype(np.float64)).reshape(120, 160)
    assert np.abs(direct - as_matrix).max() < 1e-5
    assert optics_of(PROFILE, psf_px=0.0).blur(image) is image


@pytest.mark.parametrize("profile", [PROFILE, OBLIQUE], ids=["default", "oblique"])
def test_as_measured_is_the_frame_registered_onto_the_grid(profile: CameraProfile) -> None:
    """What calibration compares: a field on a fine grid, measured on a coarse one, equals
    rendering it and registering the frame, to float32 rounding."""
    optics = optics_of(profile)
    ny, nx = 120, 200
    y, x = np.mgrid[0:ny, 0:nx]
    field = AMBIENT + 60.0 * np.exp(-(((x - 90) / 8.0) ** 2) - ((y - 50) / 3.0) ** 2)
    fine = ((5.0, 5.0), 0.25, (ny, nx))
    coarse = ((5.0, 5.0), 1.0, (30, 50))
    image = optics.image(field, *fine[:2], AMBIENT)
    registered, mask = optics.registration.sample_to_grid(
        Frame(0.0, image, np.ones(image.shape, bool), 0), *coarse
    )
    matrix, coverage = optics.as_measured(fine, coarse)
    seen = AMBIENT + (matrix @ (field.ravel() - AMBIENT)).reshape(30, 50)
    assert mask.all() and (coverage > 0.99).all()
    assert np.abs(seen - registered).max() < 2e-3
    assert seen.max() > AMBIENT + 30.0


def test_optics_refuse_a_negative_blur() -> None:
    with pytest.raises(ValueError, match="psf_px"):
        optics_of(PROFILE, psf_px=-1.0)
