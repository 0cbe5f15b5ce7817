"""Conformance with IGSIO's four reference reconstructions (../shared/conformance/igsio).

IGSIO's own criterion: the same extent and at most 2 grey levels of difference in every voxel.
"""

import numpy as np
import pytest

from rsv_drake.reconstruction import (
    read_plus_config,
    read_sequence,
    read_volume,
    reconstruct,
    resolve_chain,
)

CASES = [
    ("SpinePhantom_NN_MEAN", "NNMEAN"),
    ("SonixRP_TRUS_D70mm_NN_LATE", "NNLATE"),
    ("SonixRP_TRUS_D70mm_LN_MEAN", "LNMEAN"),
    ("SpinePhantom_LN_MAXI", "LNMAXI"),
]


@pytest.fixture(scope="module")
def igsio(shared_dir):
    d = shared_dir / "conformance" / "igsio"
    if not d.is_dir():
        pytest.skip(f"{d} is absent: IGSIO conformance data not available")
    return d, read_sequence(d / "SpinePhantomFreehand.igs.mha")


@pytest.mark.parametrize("config,ref", CASES)
def test_matches_igsio_reference(igsio, config, ref):
    d, seq = igsio
    cfg = read_plus_config(d / f"Config_VolumeReconstruction_{config}.xml")
    mats, ok = resolve_chain("Image", "Reference", seq.transforms, seq.statuses, cfg.transforms)
    vol = _reconstruct_memo(seq.frames, mats, ok, cfg.settings, config)
    expected = read_volume(d / f"VolumeReconstructorTest{ref}volumeRef.mha")
    assert vol.grid.shape_xyz == expected.grid.shape_xyz
    # the reference stores the origin with 6 significant digits
    assert np.allclose(vol.grid.origin_mm, expected.grid.origin_mm, atol=1e-3)
    assert np.allclose(vol.grid.spacing_mm, expected.grid.spacing_mm)
    diff = np.abs(vol.data.astype(int) - expected.data.astype(int))
    within2 = float((diff <= 2).mean())
    print(
        f"{config}: within 2 levels {within2:.6f}, max diff {diff.max()}, "
        f"exact {(diff == 0).mean():.6f}"
    )
    assert diff.max() <= 2
    assert within2 == 1.0


# How a probe with each orientation stores the MF frames of the IGSIO sweep: U reverses the
# columns (image x toward the unmarked side), N the rows (row 0 farthest from the face).
RESTORED = {"UF": (True, False), "MN": (False, True), "UN": (True, True)}


@pytest.fixture(scope="module")
def restored(igsio, tmp_path_factory):
    """The IGSIO sweep re-stored in UF, MN and UN: pixels flipped here (not by our writer) and the
    orientation field set, as PLUS stores a sweep of a probe with that orientation."""
    from rsv_drake.reconstruction import Sequence, write_sequence

    _, seq = igsio
    folder = tmp_path_factory.mktemp("orient")
    paths = {}
    for code, (flip_x, flip_y) in RESTORED.items():
        frames = seq.frames[:, :: -1 if flip_y else 1, :: -1 if flip_x else 1]
        stored = Sequence(
            frames=np.ascontiguousarray(frames),
            timestamps=seq.timestamps,
            transforms=seq.transforms,
            statuses=seq.statuses,
            orientation="MF",
        )
        path = write_sequence(folder / f"spine_{code}.igs.mha", stored, compress=False)
        blob = path.read_bytes()
        field = b"UltrasoundImageOrientation = MF\n"
        assert blob.count(field) == 1
        path.write_bytes(blob.replace(field, f"UltrasoundImageOrientation = {code}\n".encode()))
        paths[code] = path
    return paths


_RECONSTRUCTIONS: dict[str, object] = {}


def _reconstruct_memo(frames, mats, ok, settings, key):
    """``reconstruct`` is a pure function of frames, poses and settings: memoized by a hash of
    them, a reader that gives back the MF frames bit for bit costs no second reconstruction per
    configuration, and one that does not gets its own (and fails the comparison)."""
    import hashlib

    h = hashlib.sha256()
    for a in (frames, mats, ok):
        h.update(np.ascontiguousarray(a).tobytes())
    digest = f"{key}:{h.hexdigest()}"
    if digest not in _RECONSTRUCTIONS:
        _RECONSTRUCTIONS[digest] = reconstruct(frames, mats, settings, valid=ok)
    return _RECONSTRUCTIONS[digest]


@pytest.mark.parametrize("orientation", sorted(RESTORED))
@pytest.mark.parametrize("config,ref", CASES)
def test_restored_orientation_matches_igsio_reference(igsio, restored, orientation, config, ref):
    d, original = igsio
    seq = read_sequence(restored[orientation])
    assert seq.orientation == orientation
    assert np.array_equal(seq.frames, original.frames)  # back in PLUS's MF
    cfg = read_plus_config(d / f"Config_VolumeReconstruction_{config}.xml")
    mats, ok = resolve_chain("Image", "Reference", seq.transforms, seq.statuses, cfg.transforms)
    vol = _reconstruct_memo(seq.frames, mats, ok, cfg.settings, config)
    expected = read_volume(d / f"VolumeReconstructorTest{ref}volumeRef.mha")
    assert vol.grid.shape_xyz == expected.grid.shape_xyz
    assert np.allclose(vol.grid.origin_mm, expected.grid.origin_mm, atol=1e-3)
    diff = np.abs(vol.data.astype(int) - expected.data.astype(int))
    within2 = float((diff <= 2).mean())
    print(f"{orientation} {config}: within 2 levels {within2:.6f}, max diff {diff.max()}")
    assert diff.max() <= 2
    assert within2 == 1.0
