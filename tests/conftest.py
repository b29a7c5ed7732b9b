"""Shared fixtures: the Warp devices to test on (CPU always, CUDA when present)."""

import logging

import pytest


def _devices():
    try:
        import warp as wp
    except ImportError:  # a machine with PyTorch but not Warp runs the learning tests alone
        return ["cpu"]

    wp.config.log_level = logging.WARNING
    devices = ["cpu"]
    if wp.is_cuda_available():
        devices.append(pytest.param("cuda:0", marks=pytest.mark.gpu))
    return devices


@pytest.fixture(params=_devices())
def device(request):
    """A Warp device name: every simulator test runs on each available device."""
    return request.param


@pytest.fixture(scope="session")
def cpu_kernels():
    """Skips a test whose reference is rendered on the CPU where Warp cannot compile CPU kernels
    (a Warp build without its LLVM library, as on a GPU host given only the CUDA half)."""
    import warp as wp

    if not wp.is_cpu_available():
        pytest.skip("Warp cannot compile CPU kernels here (no LLVM library), so the CPU-made reference cannot be built")
