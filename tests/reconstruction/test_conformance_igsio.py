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
    vol = reconstruct(seq.frames, mats, cfg.settings, valid=ok)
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
