"""The notebooks: committed without outputs, and each executed in quick mode (RSV_NOTEBOOK_QUICK=1)
with what it prints checked against the physics it shows."""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
NAMES = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))


def test_there_are_five_notebooks():
    assert len(NAMES) == 5 and NAMES[0].startswith("01_") and NAMES[-1].startswith("05_")


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_committed_clean_with_title_and_setup(name):
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.outputs == [] and c.execution_count is None for c in code), "clear the outputs"
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# ")
    assert nb.cells[1].cell_type == "code" and "RSV_NOTEBOOK_QUICK" in nb.cells[1].source
    # No logic of their own: no function or class definitions, everything from rsv_drake.
    assert not any(re.search(r"^\s*(def|class) ", c.source, re.M) for c in code)
    assert any("from rsv_drake" in c.source for c in code)


def _kernel_name() -> str:
    from jupyter_client.kernelspec import KernelSpecManager

    return "rsv_drake" if "rsv_drake" in KernelSpecManager().find_kernel_specs() else "python3"


def _execute(name: str, tmp_path: Path, monkeypatch, **env) -> tuple[str, int]:
    """Run a notebook in quick mode; returns its printed text and the number of images."""
    from jupyter_client.manager import KernelManager
    from nbclient import NotebookClient

    monkeypatch.setenv("RSV_NOTEBOOK_QUICK", "1")
    monkeypatch.setenv("RSV_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    for key, value in env.items():
        monkeypatch.setenv(key, str(value))
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    # IPC sockets in tmp_path: the kernel opens no TCP port.
    km = KernelManager(kernel_name=_kernel_name(), transport="ipc", ip=str(tmp_path / "kernel"))
    client = NotebookClient(nb, km=km, timeout=300, resources={"metadata": {"path": tmp_path}})
    client.execute()  # raises CellExecutionError naming the failing cell
    text, images = [], 0
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("name") == "stdout":
                text.append(out["text"])
            images += "image/png" in out.get("data", {})
    return "".join(text), images


def _floats(pattern: str, text: str) -> list[tuple]:
    return [tuple(float(g) for g in m.groups()) for m in re.finditer(pattern, text)]


@pytest.mark.slow
def test_station_and_contact_notebook(tmp_path, monkeypatch):
    text, images = _execute("01_station_and_contact.ipynb", tmp_path, monkeypatch)
    rows = _floats(
        r"tilt +([\d.]+) deg: force ([\d.]+) N .*face in contact ([\d.]+), coupled elements (\d+)",
        text,
    )
    assert [r[0] for r in rows] == [0.0, 20.0]
    (_, f0, frac0, n0), (_, f20, frac20, n20) = rows
    assert abs(f0 - 5.0) < 0.5 and abs(f20 - 5.0) < 0.5  # the force loop holds the setpoint
    assert frac0 > 0.95 and n0 == 128  # flat: the whole face couples
    assert frac20 < 0.9 and n20 < 120  # tilted: one side lifts off
    assert images >= 4


@pytest.mark.slow
def test_imaging_and_segmentation_notebook(tmp_path, monkeypatch):
    text, images = _execute("02_imaging_and_segmentation.ipynb", tmp_path, monkeypatch)
    m = re.search(
        r"tilt 20 deg: .*coupled elements (\d+) of (\d+), shadow left (\w+) right (\w+)", text
    )
    assert m, text[-1000:]
    assert int(m.group(1)) < int(m.group(2))
    assert (m.group(3) == "True") != (m.group(4) == "True")  # a shadow on exactly one side
    assert images >= 3
    from rsv_drake.segmentation.weights import DEFAULT_WEIGHTS

    if DEFAULT_WEIGHTS.exists():  # the shipped network finds the lobe in the frames shown
        m = re.search(r"QuickNAT Dice against the label slice: ([\d., ]+)", text)
        assert m, text[-1000:]
        dices = [float(v) for v in m.group(1).split(",")]
        assert len(dices) >= 2 and min(dices) > 0.8, dices
    else:
        assert "no QuickNAT weights" in text


@pytest.mark.slow
def test_stepped_scan_notebook(tmp_path, monkeypatch):
    text, images = _execute("03_guided_scan_step_by_step.ipynb", tmp_path, monkeypatch)
    modes = re.findall(r"t = +[\d.]+ s +lobe right (\w+)", text)
    assert modes[0] in ("settle", "seek_first_end") and modes[-1] == "done"
    assert "record" in modes and "first_end" in text and "second_end" in text
    frames = int(re.search(r"(\d+) frames recorded", text).group(1))
    assert frames > 50
    replay = tmp_path / "out" / "stepped_scan" / "replay.html"
    assert replay.stat().st_size > 100_000 and images >= 2


@pytest.mark.slow
def test_compounding_and_volumetry_notebook(tmp_path, monkeypatch, quick_scan):
    scan_dir, report = quick_scan
    text, images = _execute(
        "04_compounding_and_volumetry.ipynb", tmp_path, monkeypatch, RSV_NOTEBOOK_SCAN_DIR=scan_dir
    )
    ((mask_ml, true_ml, err, dice),) = _floats(
        r"right lobe: ([\d.]+) ml compounded, ([\d.]+) ml true \(error ([-+\d.]+) %\); "
        r"Dice ([\d.]+)",
        text,
    )
    assert abs(err) < 8.0 and dice > 0.85
    assert abs(true_ml - report["ground_truth_ml"]) < 1e-2
    ((ellipsoid_ml,),) = _floats(r"ellipsoid ([\d.]+) ml \(voxels", text)
    assert 0.5 * true_ml < ellipsoid_ml < 2.0 * true_ml  # a mask is no ellipsoid
    act = dict(re.findall(r"(ground truth|voxel count|ellipsoid) *: .*-> +(\d+) MBq", text))
    assert set(act) == {"ground truth", "voxel count", "ellipsoid"}
    # Marinelli is linear in the volume: the activity error is the volume error.
    assert float(act["voxel count"]) / float(act["ground truth"]) == pytest.approx(
        report["volume_ml"] / true_ml, rel=0.02
    )
    assert images >= 1


@pytest.mark.slow
def test_hardware_notebook(tmp_path, monkeypatch):
    text, images = _execute("05_hardware_mode.ipynb", tmp_path, monkeypatch)
    ((mean, rms),) = _floats(r"mean ([\d.]+) N, RMS error ([\d.]+) N \(setpoint", text)
    assert abs(mean - 5.0) < 0.5 and rms < 0.5
    assert "safety_stop" in text or "STOP" in text
    assert images >= 1
    if "no private network namespace" not in text:
        assert "client force:" in text
