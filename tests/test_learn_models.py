"""Tests of the view graphs and the classifiers' frozen-classifier interface (tiny models, CPU)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch_geometric.nn import GCNConv

from learn.classifiers.avg import AngularViewGraph, fully_connected_edges, graph_positions, wrap_angle_rad
from learn.classifiers.baselines import knn_ring_edges
from learn.core.config import EncoderConfig, ModelConfig, ModelKind
from learn.classifiers.factory import build_model
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)

KINDS = [kind.value for kind in ModelKind]
TINY_ENCODER = EncoderConfig(stage_widths=(4, 8, 8, 8), stage_blocks=(1, 1, 1, 1))
DEVICES = ["cpu", pytest.param("cuda", marks=[pytest.mark.gpu, pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA device")])]
SLOT_RAD = 2.0 * math.pi / 6


def tiny_model(kind: str, seed: int = 0, device: str = "cpu"):
    torch.manual_seed(seed)
    model = build_model(ModelConfig(kind=kind, encoder=TINY_ENCODER)).to(device).eval()
    if kind == "imvp":
        _fill_random_cpts(model, seed)
    return model


def _fill_random_cpts(model, seed: int) -> None:
    """Give an IMVP model random (fitted-looking) CPTs so its Bayes path is exercised."""
    from learn.classifiers.imvp import IMVPBayesNet

    rng = np.random.default_rng(seed)
    cfg = model.config

    def table(*shape):
        values = rng.uniform(0.1, 1.0, shape)
        return values / values.sum(axis=-1, keepdims=True)

    model.set_bayes_net(IMVPBayesNet(table(cfg.class_count), table(cfg.class_count, cfg.volume_bin_count),
                                     table(cfg.class_count, cfg.aspect_bins, cfg.class_count),
                                     table(cfg.volume_bin_count, cfg.aspect_bins, cfg.volume_bin_count),
                                     cfg.view_count))


def random_view_sets(graph_count: int, feature_dim: int, seed: int = 0):
    """Random view sets of 1..6 views: slots in random capture order, features, angles, batch."""
    rng = np.random.default_rng(seed)
    slots, batch = [], []
    for g in range(graph_count):
        size = int(rng.integers(1, 7))
        slots.append(rng.permutation(6)[:size])
        batch += [g] * size
    slots_flat = np.concatenate(slots)
    features = torch.from_numpy(rng.normal(size=(slots_flat.size, feature_dim)).astype(np.float32)).abs()
    angles = torch.from_numpy((slots_flat * SLOT_RAD).astype(np.float32))
    return features, angles, torch.tensor(batch), slots


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("device", DEVICES)
def test_shapes_for_one_to_six_views(kind, device):
    """Every model maps 1..6 views, in any order, to features [n, F] and logits [1, 5]."""
    model = tiny_model(kind, device=device)
    rng = np.random.default_rng(1)
    for view_count in range(1, 7):
        slots = rng.permutation(6)[:view_count]
        images = torch.rand(view_count, 1, 32, 32, device=device)
        angles = torch.tensor(slots * SLOT_RAD, dtype=torch.float32, device=device)
        with torch.no_grad():
            features = model.encode(images)
            logits = model.classify_features(features, angles)
            assert torch.allclose(model(images, angles), logits)
        assert features.shape == (view_count, model.feature_dim)
        assert logits.shape == (1, 5) and torch.isfinite(logits).all()


@pytest.mark.parametrize("kind", KINDS)
def test_batch_of_graphs_gives_one_row_each(kind):
    """A batch of six graphs of sizes 1..6 gives logits [6, 5]."""
    model = tiny_model(kind)
    sizes = torch.arange(1, 7)
    batch = torch.repeat_interleave(torch.arange(6), sizes)
    angles = torch.cat([torch.arange(int(s)) * SLOT_RAD for s in sizes]).float()
    with torch.no_grad():
        logits = model.classify_features(torch.rand(int(sizes.sum()), model.feature_dim), angles, batch)
    assert logits.shape == (6, 5)


@pytest.mark.parametrize("kind", KINDS)
def test_batch_invariance_of_features_path(kind):
    """A graph's logits are the same alone and inside a batch of 64 graphs."""
    model = tiny_model(kind)
    features, angles, batch, _ = random_view_sets(64, model.feature_dim, seed=2)
    with torch.no_grad():
        batched = model.classify_features(features, angles, batch)
        for g in (0, 17, 63):
            rows = batch == g
            alone = model.classify_features(features[rows], angles[rows])
            torch.testing.assert_close(alone[0], batched[g], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_batch_invariance_from_images(kind):
    """Through the encoder (eval mode) too, batch 1 and batch 64 give the same outputs."""
    model = tiny_model(kind)
    _, angles, batch, _ = random_view_sets(64, 1, seed=3)
    images = torch.rand(batch.shape[0], 1, 32, 32)
    with torch.no_grad():
        batched = model(images, angles, batch)
        for g in (0, 40):
            rows = batch == g
            torch.testing.assert_close(model(images[rows], angles[rows])[0], batched[g], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kind", ["gmvatr", "view-gcn", "sv"])
def test_order_invariant_models_ignore_view_order(kind):
    """GMVATR without AVG, View-GCN and SV give the same logits for any order of the views."""
    model = tiny_model(kind)
    rng = np.random.default_rng(4)
    for view_count in (2, 4, 6):
        slots = rng.permutation(6)[:view_count]
        features = torch.rand(view_count, model.feature_dim)
        angles = torch.tensor(slots * SLOT_RAD, dtype=torch.float32)
        with torch.no_grad():
            reference = model.classify_features(features, angles)
            for _ in range(3):
                order = torch.from_numpy(rng.permutation(view_count))
                torch.testing.assert_close(model.classify_features(features[order], angles[order]), reference,
                                           atol=1e-5, rtol=1e-5)


def test_gmvatr_without_avg_ignores_angles():
    """With all edge weights 1, GMVATR does not look at the angles at all."""
    model = tiny_model("gmvatr")
    features = torch.rand(4, model.feature_dim)
    with torch.no_grad():
        a = model.classify_features(features, torch.tensor([0.0, 1.0, 2.0, 3.0]))
        b = model.classify_features(features, torch.tensor([5.0, 0.1, 4.0, 2.5]))
    torch.testing.assert_close(a, b)


def test_gmvatr_avg_depends_only_on_features_angles_and_order():
    """GMVATR+AVG: permuting graphs in a batch or rotating all angles (relabelling the slots)
    changes no graph's output; changing the capture order may."""
    model = tiny_model("gmvatr-avg")
    features, angles, batch, slots = random_view_sets(16, model.feature_dim, seed=5)
    with torch.no_grad():
        reference = model.classify_features(features, angles, batch)
        # Same graphs, batched in another order.
        order = np.random.default_rng(6).permutation(16)
        rows = torch.cat([torch.nonzero(batch == g).view(-1) for g in order])
        new_batch = torch.repeat_interleave(torch.arange(16), torch.tensor([len(slots[g]) for g in order]))
        permuted = model.classify_features(features[rows], angles[rows], new_batch)
        torch.testing.assert_close(permuted, reference[torch.from_numpy(order)], atol=1e-5, rtol=1e-5)
        # Every angle rotated by one slot (and by an arbitrary offset): the slot labels change,
        # the angle differences do not.
        for offset in (SLOT_RAD, 2.345):
            rotated = model.classify_features(features, angles + offset, batch)
            torch.testing.assert_close(rotated, reference, atol=1e-4, rtol=1e-4)
        # The AVG sees the capture order (i, j inputs), so reversing a graph's views changes it.
        multi = next(g for g in range(16) if len(slots[g]) >= 3)
        rows = torch.nonzero(batch == multi).view(-1)
        forward = model.classify_features(features[rows], angles[rows])
        backward = model.classify_features(features[rows.flip(0)], angles[rows.flip(0)])
    assert not torch.allclose(forward, backward, atol=1e-6)


def test_avg_uses_within_graph_positions():
    """AVG edge inputs use each graph's own positions, so weights ignore batch placement."""
    avg = AngularViewGraph(8)
    angles = torch.tensor([0.3, 1.2, 2.0, 0.3, 1.2, 2.0])
    batch = torch.tensor([0, 0, 0, 1, 1, 1])
    edge_index, weight = avg(angles, batch, 2)
    assert edge_index.shape[1] == 18
    first, second = edge_index[1] < 3, edge_index[1] >= 3
    torch.testing.assert_close(weight[first], weight[second])
    _, positions = fully_connected_edges(batch, 2)
    inputs = avg.edge_inputs(angles, edge_index, positions)
    assert inputs[:, 1:].max() == 2 and inputs[:, 1:].min() == 0


def test_fully_connected_edges_include_self_loops():
    """Graphs of 3 and 2 nodes get all 9 + 4 ordered pairs, self loops included, none across."""
    batch = torch.tensor([0, 0, 0, 1, 1])
    edge_index, positions = fully_connected_edges(batch, 2)
    pairs = {tuple(e) for e in edge_index.t().tolist()}
    expected = {(a, b) for group in ([0, 1, 2], [3, 4]) for a in group for b in group}
    assert pairs == expected and edge_index.shape[1] == 13
    assert positions.tolist() == [0, 1, 2, 0, 1]
    counts, ptr, _ = graph_positions(batch, 2)
    assert counts.tolist() == [3, 2] and ptr.tolist() == [0, 3]


@pytest.mark.parametrize("angle, expected", [
    pytest.param(0.0, 0.0, id="zero"),
    pytest.param(math.pi, math.pi, id="plus-pi"),
    pytest.param(-math.pi, math.pi, id="minus-pi-maps-to-plus"),
    pytest.param(1.5 * math.pi, -0.5 * math.pi, id="three-quarter-turn"),
    pytest.param(2.0 * math.pi - 1e-6, -1e-6, id="just-below-full-turn"),
    pytest.param(-5.0 * math.pi / 3, math.pi / 3, id="negative-wrap"),
])
def test_wrap_angle(angle, expected):
    """Wrapped differences lie in (-pi, pi], with opposite views always at +pi."""
    assert float(wrap_angle_rad(torch.tensor(angle, dtype=torch.float64))) == pytest.approx(expected, abs=1e-5)


def test_wrap_angle_of_opposite_views_is_stable_in_float32():
    """Opposite views get +pi whatever the float32 rounding of their absolute angles."""
    base = torch.linspace(0, 2 * math.pi, 97, dtype=torch.float32)
    delta = wrap_angle_rad((base + math.pi) - base)
    torch.testing.assert_close(delta, torch.full_like(delta, math.pi))


@pytest.mark.parametrize("angles_deg, k, expected", [
    pytest.param([0, 60, 120, 180, 240, 300], 2,
                 {(a, b) for a in range(6) for b in range(6) if (a - b) % 6 in (0, 1, 5)}, id="full-ring"),
    pytest.param([0, 120, 240, 60], 1,
                 {(0, 3), (3, 0), (3, 1), (1, 3)} | {(1, 2), (2, 1), (2, 0), (0, 2)} | {(i, i) for i in range(4)},
                 id="ties-kept"),
    pytest.param([0, 180, 90], 2, {(a, b) for a in range(3) for b in range(3)}, id="small-is-complete"),
    pytest.param([30], 2, {(0, 0)}, id="single-view"),
])
def test_knn_ring_edges(angles_deg, k, expected):
    """kNN-on-ring graphs: wrap-around neighbours, ties at the k-th distance kept, symmetric."""
    angles = torch.deg2rad(torch.tensor(angles_deg, dtype=torch.float32))
    edges = knn_ring_edges(angles, torch.zeros(len(angles_deg), dtype=torch.long), 1, k)
    assert {tuple(e) for e in edges.t().tolist()} == expected


def dense_gcn_layer(x, adjacency, conv: GCNConv):
    """Oracle: D^-1/2 A D^-1/2 X W + b with A[target, source] and D the row sums."""
    degree = adjacency.sum(dim=1)
    scale = degree.pow(-0.5)
    normalised = scale[:, None] * adjacency * scale[None, :]
    return normalised @ (x @ conv.lin.weight.t()) + conv.bias


def test_sparse_gcnconv_matches_dense_layer():
    """PyG's GCNConv on an edge list with asymmetric weights equals the dense formula."""
    torch.manual_seed(0)
    conv = GCNConv(5, 3, add_self_loops=False, normalize=True)
    torch.nn.init.normal_(conv.bias)
    x = torch.rand(4, 5)
    edge_index, _ = fully_connected_edges(torch.zeros(4, dtype=torch.long), 1)
    weight = torch.rand(edge_index.shape[1]) + 0.1
    adjacency = torch.zeros(4, 4)
    adjacency[edge_index[1], edge_index[0]] = weight
    torch.testing.assert_close(conv(x, edge_index, weight), dense_gcn_layer(x, adjacency, conv), atol=1e-5, rtol=1e-5)
    sparse = torch.sparse_coo_tensor(edge_index.flip(0), weight, (4, 4)).coalesce()
    torch.testing.assert_close(conv(x, sparse), dense_gcn_layer(x, adjacency, conv), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("kind", ["gmvatr-avg", "gmvatr"])
def test_gmvatr_matches_dense_reimplementation(kind):
    """The whole GMVATR head (sparse message passing) equals a dense per-graph re-implementation."""
    model = tiny_model(kind)
    features, angles, batch, _ = random_view_sets(8, model.feature_dim, seed=7)
    with torch.no_grad():
        logits = model.classify_features(features, angles, batch)
        for g in range(8):
            rows = torch.nonzero(batch == g).view(-1)
            x, theta, n = features[rows], angles[rows], rows.numel()
            if model.use_avg:
                delta = wrap_angle_rad(theta[None, :] - theta[:, None])  # [i, j] = theta_j - theta_i
                i = torch.arange(n).float()[:, None].expand(n, n)
                j = torch.arange(n).float()[None, :].expand(n, n)
                adjacency = torch.sigmoid(model.avg.mlp(torch.stack([delta, i, j], -1))).squeeze(-1)
            else:
                adjacency = torch.ones(n, n)
            for conv in model.gnn.convs:
                x = torch.relu(dense_gcn_layer(x, adjacency, conv))
            dense = model.gnn.head(x.mean(dim=0))
            torch.testing.assert_close(dense, logits[g], atol=1e-5, rtol=1e-5)


def test_sv_fusion_rules():
    """SV+MEAN averages view probabilities; SV+OR takes the per-class max, renormalised."""
    model = tiny_model("sv")
    features = torch.rand(3, model.feature_dim)
    with torch.no_grad():
        views = torch.softmax(model.view_logits(features), -1)
        model.fusion = "mean"
        mean = torch.softmax(model.classify_features(features, torch.zeros(3)), -1)[0]
        model.fusion = "or"
        fused_or = torch.softmax(model.classify_features(features, torch.zeros(3)), -1)[0]
    torch.testing.assert_close(mean, views.mean(0))
    torch.testing.assert_close(fused_or, views.max(0).values / views.max(0).values.sum())


def test_imvp_bayes_path_matches_numpy_net():
    """IMVP's batched torch posterior equals the numpy Bayes net on each graph."""
    from learn.classifiers.imvp import Observation

    model = tiny_model("imvp", seed=3)
    features, angles, batch, slots = random_view_sets(6, model.feature_dim, seed=8)
    net = model.bayes_net()
    with torch.no_grad():
        probs = torch.softmax(model.classify_features(features, angles, batch), -1).double().numpy()
        shape_obs, volume_obs = model.observations(features)
    for g in range(6):
        rows = torch.nonzero(batch == g).view(-1)
        first = int(slots[g][0])
        observations = [Observation((int(s) - first) % 6, int(shape_obs[r]), int(volume_obs[r]))
                        for s, r in zip(slots[g], rows)]
        np.testing.assert_allclose(probs[g], net.posterior(observations), atol=1e-5)


def test_encoder_handles_single_channel_and_blank_views():
    """The encoder takes [V, 1, H, W]; an all-zero view gives finite features."""
    model = tiny_model("sv")
    with torch.no_grad():
        features = model.encode(torch.zeros(2, 1, 32, 32))
    assert torch.isfinite(features).all()
    with pytest.raises(ValueError, match=r"\[V, 1, H, W\]"):
        model.encode(torch.zeros(2, 3, 32, 32))


def test_resnet50_encoder_takes_one_channel():
    """The ResNet-50 option has a one-channel stem and 2048 features."""
    model = build_model(ModelConfig(kind="sv", encoder=EncoderConfig(arch="resnet50"))).eval()
    assert model.encoder.backbone.conv1.in_channels == 1 and model.feature_dim == 2048
    with torch.no_grad():
        assert model.encode(torch.rand(1, 1, 120, 120)).shape == (1, 2048)
