"""A missing heavy dependency fails in its one home with one clear project error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def _run_without(package: str, code: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh interpreter in which ``import package`` fails."""
    prelude = f"import sys; sys.modules[{package!r}] = None\n"
    return subprocess.run([sys.executable, "-c", prelude + code], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=300)


def test_a_missing_torch_geometric_raises_one_learn_error_naming_it():
    """Importing a graph model without torch_geometric raises LearnError with the install command."""
    result = _run_without("torch_geometric", (
        "from learn.core.errors import LearnError\n"
        "try:\n"
        "    import learn.classifiers.gmvatr\n"
        "except LearnError as error:\n"
        "    print('LearnError:', error)\n"))
    assert result.returncode == 0, result.stderr
    assert "LearnError:" in result.stdout and "torch_geometric" in result.stdout
    assert 'pip install "torch-geometric' in result.stdout


def test_a_missing_pgmpy_raises_one_learn_error_and_the_fit_falls_back_to_counting():
    """Without pgmpy the exact reference raises LearnError; the CPT fit still runs (numpy counts)."""
    result = _run_without("pgmpy", (
        "import numpy as np\n"
        "from learn.core.errors import LearnError\n"
        "from learn.classifiers.imvp import IMVPBayesNet\n"
        "z = np.zeros(4, dtype=np.int64)\n"
        "net = IMVPBayesNet.fit(z, z, z, z, z, class_count=2, volume_bin_count=2, aspect_bin_count=2,"
        " view_count=2)\n"
        "print('prior', net.class_prior.tolist())\n"
        "try:\n"
        "    net.to_pgmpy()\n"
        "except LearnError as error:\n"
        "    print('LearnError:', error)\n"))
    assert result.returncode == 0, result.stderr
    # 4 records of class 0, pseudo count 1: (4 + 1) / 6 and 1 / 6.
    assert "prior [0.8333333333333334, 0.16666666666666666]" in result.stdout
    assert "LearnError:" in result.stdout and "pgmpy" in result.stdout


def test_the_compact_encoder_trains_without_importing_torchvision():
    """A compact encoder is built, run forward and backward with torchvision unimportable (its
    import costs every learn process about 1.5 s); the ResNet-50 arch still names torchvision."""
    result = _run_without("torchvision", (
        "import torch\n"
        "from learn.core.config import EncoderConfig\n"
        "from learn.classifiers.encoder import ViewEncoder\n"
        "encoder = ViewEncoder(EncoderConfig(stage_blocks=(1, 1, 1, 1)))\n"
        "encoder(torch.rand(2, 1, 120, 120)).sum().backward()\n"
        "print('ok')\n"))
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"


def test_the_compact_encoder_is_torchvisions_block_for_block():
    """The project's BasicBlock has torchvision's parameter names and creation order: from one seed
    the same initial weights, the same outputs and the same gradients, bit for bit (checkpoints of
    either load into the other)."""
    import torch
    import torchvision.models.resnet as tv

    import learn.classifiers.encoder as encoder_module
    from learn.core.config import EncoderConfig

    config = EncoderConfig(stage_blocks=(2, 1, 1, 1))  # a stage of two blocks: identity shortcuts too
    torch.manual_seed(0)
    ours = encoder_module.ViewEncoder(config)
    own = (encoder_module.BasicBlock, encoder_module.conv1x1)
    encoder_module.BasicBlock, encoder_module.conv1x1 = tv.BasicBlock, tv.conv1x1
    try:
        torch.manual_seed(0)
        reference = encoder_module.ViewEncoder(config)
    finally:
        encoder_module.BasicBlock, encoder_module.conv1x1 = own
    assert not any(isinstance(m, tv.BasicBlock) for m in ours.modules())
    assert any(isinstance(m, tv.BasicBlock) for m in reference.modules())
    a, b = ours.state_dict(), reference.state_dict()
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
    images = torch.rand(4, 1, 120, 120, generator=torch.Generator().manual_seed(1)) * 0.05
    out_a, out_b = ours(images), reference(images)
    assert torch.equal(out_a, out_b)
    out_a.square().sum().backward()
    out_b.square().sum().backward()
    assert all(torch.equal(p.grad, q.grad) for p, q in zip(ours.parameters(), reference.parameters()))
