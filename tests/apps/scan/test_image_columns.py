"""An oracle scan that synthesizes only the image columns its correction rules read gives the
full scan's results (``ultrasound.image_columns: consumed``, used by the studies' oracle scans)."""

from __future__ import annotations

import numpy as np
import pytest

from rsv_drake.apps.scan.run import run
from rsv_drake.errors import DefinitionError
from rsv_drake.guidance.rules import consumed_image_columns, correction_setting
from rsv_drake.scenario import load_scenario


def _scenario(tmp_path, columns: str, extra: str = ""):
    recorder = "null" if columns == "consumed" else f"{{directory: '{tmp_path}/rec'}}"
    return load_scenario(
        scenario_name="OracleScan",
        data=f"""
phantom: normal_small
random_seed: 3
guidance: {{speed_m_per_s: 0.01}}
scan: {{lobes: [right]}}
compounder: {{bmode: false}}
recorder: {recorder}
ultrasound: {{image_columns: {columns}}}
{extra}
""",
    )


@pytest.mark.slow
def test_consumed_columns_give_the_full_scans_volume_and_events(tmp_path):
    full = run(_scenario(tmp_path, "all"))
    part = run(_scenario(tmp_path, "consumed"))
    assert part.lobes[0].volume_ml == full.lobes[0].volume_ml
    assert part.lobes[0].frames == full.lobes[0].frames
    assert [e.to_record() for e in part.events] == [e.to_record() for e in full.events]
    assert full.completed and full.ends_found == [2]
    # The lobe's mask reaches across the midline (the isthmus, the other lobe's inner edge), so
    # its volume reads high against the lobe's truth (which splits the gland at the midline); the
    # scan's thyroid on the lobe's side of the midline is the lobe, within what we claim of the
    # oracle
    truth = full.scenario.load_phantom().ground_truth()["lobes_ml"]["right"]
    lobe = full.lobes[0]
    assert lobe.volume_ml > lobe.midline_ml
    assert abs(lobe.midline_ml / truth - 1) <= 0.01, (lobe.midline_ml, truth)
    assert part.lobes[0].midline_ml == lobe.midline_ml


def test_consumed_columns_are_the_shadow_margins_or_none():
    both = consumed_image_columns(correction_setting("both"), 254)
    assert both.sum() == 2 * 12 and both[:12].all() and both[-12:].all()
    assert np.array_equal(both, consumed_image_columns(correction_setting("shadow"), 254))
    for setting in ("none", "centering"):
        assert not consumed_image_columns(correction_setting(setting), 254).any()


@pytest.mark.parametrize(
    "extra",
    [
        "segmenter: !QuickNat {}",
        "compounder: {bmode: true}",
        "recorder: {directory: somewhere}",
    ],
)
def test_consumed_columns_only_where_nothing_else_reads_the_image(tmp_path, extra):
    with pytest.raises(DefinitionError, match="image_columns"):
        _scenario(tmp_path, "consumed", extra)


def test_unknown_image_columns_is_refused(tmp_path):
    with pytest.raises(DefinitionError, match="image_columns must be one of all, consumed"):
        _scenario(tmp_path, "some")


@pytest.mark.slow
def test_perception_in_the_callers_thread_gives_the_threaded_scan(tmp_path):
    # A study's pool worker has one core: its scan runs the workers' jobs inline
    # (run_jobs_inline); the latencies are modelled, so the scan is the threaded one
    from rsv_drake.worker import run_jobs_inline

    threaded = run(_scenario(tmp_path, "consumed"))
    run_jobs_inline()
    try:
        inline = run(_scenario(tmp_path, "consumed"))
    finally:
        run_jobs_inline(False)
    assert inline.completed and inline.ends_found == [2]
    assert inline.lobes[0].volume_ml == threaded.lobes[0].volume_ml
    assert inline.lobes[0].frames == threaded.lobes[0].frames
    assert [e.to_record() for e in inline.events] == [e.to_record() for e in threaded.events]
    seg_inline, seg_threaded = inline.segmenter_worker, threaded.segmenter_worker
    assert seg_inline["frames_segmented"] == seg_threaded["frames_segmented"] > 0
    assert seg_inline["mask_latency_ms"] == seg_threaded["mask_latency_ms"]
    assert "synthesizer (worker)" in inline.cpu["components"]
