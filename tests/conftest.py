"""Shared fixtures: the Warp devices to test on (CPU always, CUDA when present)."""

import logging
import signal

import pytest


def pytest_configure(config):
    """pytest-xdist's workers start with SIGINT ignored, and a child process inherits an ignored
    signal: give a worker Python's own handler back, so the interrupt tests' subprocesses meet
    Ctrl-C as a user's shell would deliver it."""
    if hasattr(config, "workerinput") and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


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
