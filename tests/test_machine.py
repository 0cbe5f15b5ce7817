import json

from rsv_drake.machine import describe_machine, machine_info, parse_cpuinfo

INTEL = """processor	: 0
vendor_id	: GenuineIntel
model name	: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags		: fpu sse4_2 avx avx2 avx512f avx512bw

processor	: 1
model name	: Other CPU
flags		: fpu
"""
AMD = """processor	: 0
vendor_id	: AuthenticAMD
model name	: AMD EPYC
flags		: fpu sse4_2 fma avx avx2

"""
ARM = """processor	: 0
BogoMIPS	: 50.00
Features	: fp asimd evtstrm aes
CPU implementer	: 0x41
"""


def test_parse_cpuinfo_reads_the_first_processor_and_its_widest_vector_unit():
    assert parse_cpuinfo(INTEL) == ("Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz", "avx512f")
    assert parse_cpuinfo(AMD) == ("AMD EPYC", "avx2")
    assert parse_cpuinfo(ARM) == (None, "asimd")
    assert parse_cpuinfo("") == (None, None)


def test_machine_info_is_json_and_falls_back_without_cpuinfo(tmp_path):
    (tmp_path / "cpuinfo").write_text(AMD)
    info = machine_info(tmp_path / "cpuinfo")
    assert info["cpu"] == "AMD EPYC" and info["vector_isa"] == "avx2"
    assert info["usable_cpus"] >= 1 and info["packages"]["numpy"]
    json.dumps(info)
    missing = machine_info(tmp_path / "absent")
    assert missing["vector_isa"] is None and missing["cpu"]  # platform's answer instead


def test_describe_machine_names_cpu_vector_unit_and_cores():
    info = {
        "cpu": "AMD EPYC",
        "vector_isa": "avx512f",
        "usable_cpus": 2,
        "memory_gib": 23.4,
        "python": "3.11.7",
        "load_average": [0.5, 0.4, 0.3],
    }
    assert describe_machine(info) == (
        "AMD EPYC (AVX-512), 2 CPUs, 23.4 GiB, Python 3.11.7, load average 0.50"
    )
    assert describe_machine({"cpu": None}).startswith("unknown CPU, ? CPUs")


def test_usable_cpus_follow_the_affinity_not_the_machine(monkeypatch):
    import os

    from rsv_drake.apps.studies.executors import LocalPoolExecutor
    from rsv_drake.machine import usable_cpus

    # a batch allocation of one core on a bigger machine: the default pool must not oversubscribe
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    assert usable_cpus() == 1 and LocalPoolExecutor().max_workers == 1
    assert machine_info()["usable_cpus"] == 1 and machine_info()["cpu_count"] == 64
    monkeypatch.delattr(os, "sched_getaffinity")  # macOS and Windows have no affinity call
    assert usable_cpus() == 64


def test_code_version_names_the_commit_or_falls_back_to_the_package(monkeypatch):
    import subprocess

    from rsv_drake import __version__
    from rsv_drake.machine import code_version

    code_version.cache_clear()
    v = code_version()
    assert v == __version__ or v.startswith(f"{__version__}+g")  # a git checkout names HEAD
    code_version.cache_clear()

    def no_git(*args, **kwargs):
        raise FileNotFoundError("git")

    monkeypatch.setattr(subprocess, "run", no_git)
    assert code_version() == __version__  # an installed wheel, or a machine without git
    code_version.cache_clear()
