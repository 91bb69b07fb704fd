"""CPU thread choice: busy CPUs of other processes are left to them, explicit settings win."""

from __future__ import annotations

import pytest
import torch

from aceslam import device
from aceslam.config import SlamConfig
from aceslam.errors import ConfigError


def _fake_machine(monkeypatch, *, online: int, usable: int, busy_share: float, own_s: float = 0.0) -> None:
    """A machine whose /proc/stat shows ``busy_share`` of all CPU time busy over the sample."""
    ticks = iter([(0, 0), (int(1000 * busy_share), 1000)])
    clock = iter([0.0, own_s])
    monkeypatch.setattr(device, "_cpu_ticks", lambda: next(ticks))
    monkeypatch.setattr(device.time, "process_time", lambda: next(clock))
    monkeypatch.setattr(device.time, "sleep", lambda s: None)
    monkeypatch.setattr(device.os, "cpu_count", lambda: online)
    monkeypatch.setattr(device, "usable_cpus", lambda: usable)


@pytest.mark.parametrize(
    ("online", "usable", "busy_share", "own_s", "expected"),
    [
        (2, 2, 0.02, 0.0, 2),  # idle machine: both cores
        (2, 2, 0.50, 0.0, 1),  # one core kept busy by another process
        (2, 2, 1.00, 0.0, 1),  # everything busy: still one thread
        (2, 2, 0.50, 0.1, 2),  # the busy core was this process itself (0.1 s of CPU in the 0.1 s sample)
        (8, 2, 0.25, 0.0, 1),  # 2 of 8 CPUs busy, affinity 2: they may be ours, leave one
        (8, 4, 0.0, 0.0, 4),  # the affinity mask bounds the count
    ],
)
def test_free_cpus_leaves_busy_cores(monkeypatch, online, usable, busy_share, own_s, expected):
    _fake_machine(monkeypatch, online=online, usable=usable, busy_share=busy_share, own_s=own_s)
    assert device.free_cpus(sample_s=0.1) == expected


def test_free_cpus_without_proc_stat(monkeypatch):
    monkeypatch.setattr(device, "_cpu_ticks", lambda: None)
    monkeypatch.setattr(device, "usable_cpus", lambda: 3)
    assert device.free_cpus() == 3


def test_cpu_threads_explicit_and_bounded_by_torch(monkeypatch):
    assert device.cpu_threads(5) == 5  # an explicit count is taken as it is
    monkeypatch.setattr(device, "free_cpus", lambda: 16)
    assert device.cpu_threads(None) == torch.get_num_threads()  # never above OMP_NUM_THREADS / set_num_threads
    monkeypatch.setattr(device, "free_cpus", lambda: 1)
    assert device.cpu_threads(None) == 1


def test_real_proc_stat_sample_is_sane():
    n = device.free_cpus(sample_s=0.05)
    assert 1 <= n <= device.usable_cpus()


def test_config_rejects_zero_threads():
    with pytest.raises(ConfigError, match="cpu_threads"):
        SlamConfig(cpu_threads=0)
