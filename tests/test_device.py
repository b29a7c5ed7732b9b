"""One ``--device`` rule (sonarsim.core.device.parse_device) for Warp and torch commands alike."""

import subprocess
import sys

import pytest

from sonarsim.core.device import parse_device
from sonarsim.core.errors import ConfigError


def _never() -> bool:
    raise AssertionError("cuda_available must not be asked for --device cpu")


@pytest.mark.parametrize("name", ["cpu", "cuda", "cuda:0", "cuda:3", "cuda:12"])
def test_accepted_values_pass_through(name):
    assert parse_device(name, cuda_available=lambda: True) == name


def test_cpu_never_asks_for_cuda():
    assert parse_device("cpu", cuda_available=_never) == "cpu"


def test_default_follows_the_availability_callback():
    assert parse_device(None, cuda_available=lambda: True) == "cuda"
    assert parse_device(None, cuda_available=lambda: False) == "cpu"


@pytest.mark.parametrize("name", ["gpu", "cuda:x", "cuda:-1", "cuda:", "cuda:01", "CUDA", " cpu", "cuda:1.0", "mps", ""])
def test_other_values_are_refused_in_one_line_naming_the_field(name):
    with pytest.raises(ConfigError) as info:
        parse_device(name, cuda_available=lambda: True)
    message = str(info.value)
    assert message.startswith("device must be cpu, cuda or cuda:N") and repr(name) in message
    assert info.value.fields == ("device",)
    assert "\n" not in message


@pytest.mark.parametrize("name", ["cuda", "cuda:1"])
def test_cuda_without_a_device_is_refused_with_the_fix(name):
    with pytest.raises(ConfigError, match=rf"^device {name}: no CUDA devices on this machine; use device cpu$") as caught:
        parse_device(name, cuda_available=lambda: False)
    # the library names the field; a command writes it as its flag
    from sonarsim.core.errors import flag_message

    assert caught.value.fields == ("device",)
    assert flag_message(caught.value, {"device": "--device"}) == (
        f"--device {name}: no CUDA devices on this machine; use --device cpu")


@pytest.mark.parametrize("name", ["gpu", "cuda:x", "cuda:-1"])
def test_warp_and_torch_resolvers_refuse_alike(name):
    """Both packages' resolvers apply the one rule: the same message, the project's one ConfigError."""
    from learn.core.runtime import resolve_device as torch_resolve
    from sonarsim.core.device import resolve_device as warp_resolve

    with pytest.raises(ConfigError) as warp_error:
        warp_resolve(name)
    with pytest.raises(ConfigError) as torch_error:
        torch_resolve(name)
    assert str(warp_error.value) == str(torch_error.value)


def test_resolvers_return_their_packages_devices():
    """Warp names the CUDA default ``cuda:0``; torch gives a ``torch.device``; both honour cpu."""
    import torch

    from learn.core.runtime import default_device, resolve_device as torch_resolve
    from sonarsim.core.device import resolve_device as warp_resolve

    assert warp_resolve("cpu") == "cpu" and torch_resolve("cpu") == torch.device("cpu")
    assert default_device() == ("cuda" if torch.cuda.is_available() else "cpu")
    assert torch_resolve(None) == torch.device(default_device())


def test_the_rule_imports_neither_warp_nor_torch():
    code = "import sys, sonarsim.core.device; print(sorted({'warp', 'torch'} & set(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"
