"""An oracle scan that synthesizes only the image columns its guidance reads gives the full
scan's results (ScanOptions.image_columns = "consumed", used by the studies' oracle scans)."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.apps.scan.run import (
    ScanOptions,
    check_image_columns,
    consumed_image_columns,
    run_scan,
)
from rsv_drake.errors import RsvError
from rsv_drake.guidance.scan_logic import GuidanceParams


def _options(out, image_columns: str) -> ScanOptions:
    return ScanOptions(
        out_dir=out,
        phantom="normal_small",
        segmenter="oracle",
        corrections="both",
        seed=3,
        guidance=GuidanceParams(speed_m_per_s=0.01),
        lobes=("right",),
        progress=False,
        write_figures=False,
        bmode_outputs=False,
        image_columns=image_columns,
    )


@pytest.mark.slow
def test_consumed_columns_give_the_full_scans_volume_and_events(tmp_path):
    full = run_scan(_options(tmp_path / "all", "all"))
    part = run_scan(_options(tmp_path / "consumed", "consumed"))
    assert part["lobes"][0]["volume_ml"] == full["lobes"][0]["volume_ml"]
    assert part["lobes"][0]["frames"] == full["lobes"][0]["frames"]
    assert part["events"] == full["events"]
    assert part["volume_ml"] > 1.0


def test_consumed_columns_are_the_shadow_margins_or_none():
    both = consumed_image_columns(254, GuidanceParams(corrections="both"))
    assert both.sum() == 2 * 12 and both[:12].all() and both[-12:].all()
    assert np.array_equal(both, consumed_image_columns(254, GuidanceParams(corrections="shadow")))
    for corrections in ("none", "centering"):
        assert not consumed_image_columns(254, GuidanceParams(corrections=corrections)).any()


@pytest.mark.parametrize(
    "change",
    [
        {"segmenter": "quicknat"},
        {"bmode_outputs": True},
        {"hardware": True},
        {"image_columns": "some"},
    ],
)
def test_consumed_columns_only_where_nothing_else_reads_the_image(tmp_path, change):
    options = _options(tmp_path, "consumed")
    for key, value in change.items():
        setattr(options, key, value)
    with pytest.raises(RsvError, match="image_columns"):
        check_image_columns(options)
    assert not tmp_path.joinpath("recording").exists()
