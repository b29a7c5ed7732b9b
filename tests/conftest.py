"""Shared fixtures: the Warp devices to test on (CPU always, CUDA when present)."""

import logging

import pytest


def _devices():
    import warp as wp

    wp.config.log_level = logging.WARNING
    devices = ["cpu"]
    if wp.is_cuda_available():
        devices.append(pytest.param("cuda:0", marks=pytest.mark.gpu))
    return devices


@pytest.fixture(params=_devices())
def device(request):
    """A Warp device name: every simulator test runs on each available device."""
    return request.param
