"""Throughput of the batched side scan renderer, with sweeps and an Embree peer on the same rays.

    python benchmarks/throughput.py --device cuda --views 48000 --batch 4096 --json results/performance/cuda.json
    python benchmarks/throughput.py --device cpu --views 24 --batch 12 --sweeps batch --embree --json results/performance/cpu.json

Measures, at the default settings (16 rays per pixel), over N views rendered in launches of B
views (B / K scenes of K = 6 views each, as a dataset job does):
  - ``views_per_s``: end to end (scene meshes built, views rendered, images and labels copied to
    the host), through ``render_many``'s pipeline as a dataset job runs it: on CUDA the host work
    (target meshes, pass geometry) in a pool of worker processes forked before Warp starts, split
    in pieces (``--host-processes``); and ``render_views_per_s`` (scenes resident, launches only);
  - ``rays_per_s``, ``rays_per_view``; ``raycast_rays_per_s``: the same fans through the renderer's
    own terrain query (the merged BVH, or the heightfield walk and the targets' BVH) with no
    backscatter, binning or noise (the bare query rate: the render's ceiling);
  - ``copy_bytes_per_s`` (CUDA): device-to-host copy bandwidth into pinned memory (the copies' ceiling);
  - ``bvh_build_s`` (scene building, meshes and BVHs), ``compile_s`` (first compile of the kernels
    into an empty cache);
  - peak device memory per view in a batch (CUDA).
Sweeps: batch size, rays per pixel, terrain resolution (triangles), determinism (int64 fixed-point
sums, float atomics, Warp's RUN_TO_RUN deterministic mode), BVH builder. The Embree peer
(trimesh + embreex, CPU) casts the same rays against the same scene (terrain and target merged,
first hit) so Warp-CPU and Warp-CUDA can be compared with it.
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import logging
import math
import os
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_text
from sonarsim.core.provenance import provenance_record

VIEWS_PER_SCENE = 6


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cuda", help="Warp device")
    p.add_argument("--views", type=int, default=48000, help="views rendered for the headline figures")
    p.add_argument("--batch", type=int, default=4096, help="views per launch")
    p.add_argument("--sweeps", nargs="*", default=["batch", "rays", "terrain", "determinism", "bvh", "query"],
                   choices=("batch", "rays", "terrain", "determinism", "bvh", "query"),
                   help="sweeps to run (query: the physical model's terrain query, BVH against heightfield walk)")
    p.add_argument("--sweep-views", type=int, default=None, help="views per sweep point (default: min(views, 4096))")
    p.add_argument("--embree", action="store_true", help="also cast the same rays with trimesh's Embree backend (CPU)")
    p.add_argument("--embree-views", type=int, default=12, help="views for the Embree peer comparison")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenes")
    p.add_argument("--difficulty", default="easy", help="scene ranges and sonar model (sonarsim dataset --difficulty; "
                   "physical: the physical model)")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    p.add_argument("--host-processes", type=int, default=None,
                   help="worker processes for the end-to-end run's host work (default: one per core, at most 16, on CUDA; 0 on the CPU)")
    args = p.parse_args(argv)
    if args.views < 1 or args.batch < 1:
        p.error("--views and --batch must be >= 1")
    return args


def device_name(wp, device: str) -> str:
    from sonarsim.core.provenance import cpu_model

    if device == "cpu":
        return f"{cpu_model()} ({os.cpu_count()} cores, views split over {os.cpu_count()} threads)"
    return wp.get_device(device).name


# --------------------------------------------------------------------------------------------
# The raw ray-cast kernel: the same rays and queries as cast_views, nothing else.

def raycast_kernel():
    import warp as wp

    from sonarsim.physics import _heightfield, _kernels

    @wp.kernel(enable_backward=False)
    def cast_only(
        scene_mesh: wp.uint64,
        terrain: _heightfield.Heightfield,
        p: _kernels.SonarParams,
        view_scene: wp.array(dtype=int),
        view_heading_rad: wp.array(dtype=float),
        view_fan_first: wp.array(dtype=int),
        view_fan_count: wp.array(dtype=int),
        out_flag: wp.array(dtype=int),
    ):
        v, ping_ray, k = wp.tid()
        if k >= view_fan_count[v]:
            return
        ping = ping_ray / p.along_rays
        ray = _kernels.fan_ray(p, view_heading_rad[v], view_fan_first[v], ping, ping_ray - ping * p.along_rays, k)
        # the renderer's own terrain query: the merged BVH, or the heightfield walk and the targets' BVH
        hit = _heightfield.scene_query(scene_mesh, terrain, view_scene[v], ray.origin, ray.direction, p.max_slant_range_m)
        if hit.result and hit.t < 0.0:  # never true, but the compiler cannot know: keeps the query
            out_flag[0] = 1

    return cast_only


def copy_bandwidth(wp, device: str, megabytes: int = 256, repeats: int = 5) -> float:
    """Device-to-host copy bandwidth into pinned memory [bytes/s] (the ceiling of the views' copies)."""
    src = wp.zeros(megabytes * 2**20 // 4, dtype=float, device=device)
    dst = wp.empty(src.shape, dtype=float, device="cpu", pinned=True)
    wp.copy(dst, src)
    wp.synchronize_device(device)
    start = time.perf_counter()
    for _ in range(repeats):
        wp.copy(dst, src)
    wp.synchronize_device(device)
    return repeats * src.size * 4 / (time.perf_counter() - start)


# --------------------------------------------------------------------------------------------

def make_specs(count: int, seed: int, difficulty: str = "easy"):
    from sonarsim import CLASS_NAMES, sample_scene
    from sonarsim.world.scene import DIFFICULTIES

    rng = np.random.default_rng(seed)
    classes = rng.choice(len(CLASS_NAMES), size=count, p=[0.125, 0.125, 0.125, 0.125, 0.5])
    return [sample_scene(rng, CLASS_NAMES[c], ranges=DIFFICULTIES[difficulty].scene) for c in classes]


def view_arrays(scene_count: int):
    scene_index = np.repeat(np.arange(scene_count), VIEWS_PER_SCENE)
    heading = np.tile(np.radians(np.arange(VIEWS_PER_SCENE) * 60.0), scene_count)
    seeds = np.arange(len(scene_index))
    return scene_index, heading, seeds


class Bench:
    def __init__(self, wp, device: str, difficulty: str = "easy", host=None):
        self.wp = wp
        self.host = host  # a dataset.hostpool.HostPool for the end-to-end runs' host work, or None
        self.device = device
        self.difficulty = difficulty  # scene ranges and sonar model (scene.DIFFICULTIES)
        self.cast_only = raycast_kernel()

    def sync(self):
        self.wp.synchronize_device(self.device)

    def renderer(self, **config):
        from sonarsim import SideScanRenderer
        from sonarsim.world.scene import DIFFICULTIES

        bvh = config.pop("bvh_constructor", None)
        query = config.pop("terrain_query", None)
        return SideScanRenderer(DIFFICULTIES[self.difficulty].sonar_config(**config), device=self.device, bvh_constructor=bvh,
                                terrain_query=query)

    def time_render(self, renderer, scenes, scene_index, heading, seeds, repeats: int) -> tuple[float, int]:
        renderer.render(scenes, scene_index=scene_index, heading_rad=heading, seeds=seeds)  # warm-up
        self.sync()
        start = time.perf_counter()
        for _ in range(repeats):
            out = renderer.render(scenes, scene_index=scene_index, heading_rad=heading, seeds=seeds)
        self.sync()
        return (time.perf_counter() - start) / repeats, out.ray_count

    def time_raycast(self, renderer, scenes, scene_index, heading, repeats: int) -> float:
        wp = self.wp
        d = self.device
        cfg = renderer.config
        fan_first, fan_count = renderer.fan_extent(scenes, np.asarray(scene_index))
        flag = wp.zeros(1, dtype=int, device=d)
        from sonarsim.physics import _heightfield

        terrain = scenes.heightfield if scenes.heightfield is not None else _heightfield.disabled()
        inputs = [
            scenes.scene_mesh_id, terrain, renderer.params,
            wp.array(np.asarray(scene_index, dtype=np.int32), dtype=int, device=d),
            wp.array(np.mod(heading, 2 * math.pi).astype(np.float32), dtype=float, device=d),
            wp.array(fan_first, dtype=int, device=d), wp.array(fan_count, dtype=int, device=d), flag,
        ]
        views = len(scene_index)

        def launch(a, b):
            sliced = inputs[:3] + [x[a:b] for x in inputs[3:7]] + [flag]
            dim = (b - a, cfg.image_size * cfg.along_track_rays, int(fan_count[a:b].max()))
            wp.launch(self.cast_only, dim=dim, inputs=sliced, device=d)

        def cast_all():
            # split over threads on the CPU exactly as the renderer does
            threads = min(renderer.cpu_threads, views) if d == "cpu" else 1
            bounds = np.linspace(0, views, threads + 1).round().astype(int)
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(launch, bounds[:-1], bounds[1:]))

        cast_all()
        self.sync()
        start = time.perf_counter()
        for _ in range(repeats):
            cast_all()
        self.sync()
        return (time.perf_counter() - start) / repeats

    def point(self, views: int, batch: int, seed: int, repeats: int, end_to_end: bool, **config) -> dict:
        """Render ``views`` views in launches of ``batch`` views; return the measured rates."""
        wp = self.wp
        renderer = self.renderer(**config)
        batch = min(batch, views)  # --views N renders about N views, even below one batch
        scenes_per_launch = max(1, batch // VIEWS_PER_SCENE)
        per_launch = batch if batch < VIEWS_PER_SCENE else scenes_per_launch * VIEWS_PER_SCENE
        launches = max(1, round(views / per_launch))
        specs = make_specs(scenes_per_launch * launches, seed, self.difficulty)
        chunks = [specs[i * scenes_per_launch:(i + 1) * scenes_per_launch] for i in range(launches)]
        si, heading, seeds = view_arrays(scenes_per_launch)
        if batch < VIEWS_PER_SCENE:  # fewer views than one scene has: the first `batch` of them
            si, heading, seeds = si[:batch], heading[:batch], seeds[:batch]
        jobs = [(chunk, si, heading, seeds) for chunk in chunks]
        end_to_end_s = None
        if end_to_end:
            # Warm-up on one launch, then the whole stream, as a dataset job runs it: host work
            # for the next launch overlaps the device's rendering of this one.
            stream = (lambda js: self.host.prepared_jobs(renderer.config, js)) if self.host else iter
            for _ in renderer.render_many(stream(jobs[:1])):
                pass
            start = time.perf_counter()
            for _ in renderer.render_many(stream(jobs)):
                pass
            end_to_end_s = time.perf_counter() - start
        # Where building goes: a profiling renderer synchronises after each phase.
        profiler = self.renderer(**config)
        profiler.profile = True
        profiler.build_scenes(chunks[0])
        timings = {"host_s": 0.0, "terrain_s": 0.0, "mesh_s": 0.0}
        for chunk in chunks[: min(3, launches)]:
            built = profiler.build_scenes(chunk)
            for key in timings:
                timings[key] += built.build_timings[key] / min(3, launches)
        del profiler
        scenes = renderer.build_scenes(chunks[0])
        counted_views = launches * len(si)
        build_s = sum(timings.values())
        render_only_s, ray_count = self.time_render(renderer, scenes, si, heading, seeds, repeats)
        raycast_s = self.time_raycast(renderer, scenes, si, heading, repeats)
        mem = None
        if self.device.startswith("cuda"):
            mem = wp.get_mempool_used_mem_current(self.device)
        result = {
            "terrain_query": renderer.terrain_query,
            "views": counted_views,
            "batch_views": len(si),
            "requested_batch_views": batch,
            "launches": launches,
            "triangles_per_scene": scenes.triangle_count / len(scenes),
            "rays_per_view": ray_count / len(si),
            "render_views_per_s": len(si) / render_only_s,
            "rays_per_s": ray_count / render_only_s,
            "raycast_rays_per_s": ray_count / raycast_s,
            "render_over_raycast": raycast_s / render_only_s,
            "bvh_build_s_per_launch": build_s,
            "bvh_build_s_per_view": build_s / len(si),
            "build_breakdown_s_per_launch": timings,
        }
        if end_to_end:
            result["views_per_s"] = counted_views / end_to_end_s
            result["end_to_end_s"] = end_to_end_s
        if mem is not None:
            result["device_memory_bytes_per_view"] = mem / len(si)
            result["device_memory_bytes"] = mem
        del renderer, scenes
        gc.collect()
        return result


def compile_seconds(wp, device: str) -> float:
    """Compile the simulator's kernels into an empty cache (the cost a first run pays)."""
    import sonarsim.physics._kernels as kernels

    start = time.perf_counter()
    wp.load_module(kernels, device=device)
    return time.perf_counter() - start


def determinism_sweep(bench: Bench, views: int, seed: int, repeats: int) -> list[dict]:
    """Float atomics, int64 fixed point (ours), and Warp's RUN_TO_RUN mode over float atomics."""
    wp = bench.wp
    import sonarsim.physics._kernels as kernels

    rows = []
    for name, deterministic, warp_mode in (
        ("float atomics", False, None),
        ("int64 fixed point (default)", True, None),
        ("Warp RUN_TO_RUN, float atomics", False, wp.DeterministicMode.RUN_TO_RUN),
    ):
        if warp_mode is not None:
            wp.set_module_options({"deterministic": warp_mode}, module=kernels)
        try:
            row = bench.point(views, views, seed, repeats, False, deterministic=deterministic)
        except (ValueError, RuntimeError, MemoryError) as exc:  # Warp's mode records every atomic
            rows.append({"mode": name, "error": f"{type(exc).__name__}: {exc}"})
            wp.set_module_options({"deterministic": wp.DeterministicMode.NOT_GUARANTEED}, module=kernels)
            continue
        row["mode"] = name
        # bit-identical run to run?
        renderer = bench.renderer(deterministic=deterministic)
        scenes = renderer.build_scenes(make_specs(max(1, views // VIEWS_PER_SCENE), seed, bench.difficulty))
        si, heading, seeds = view_arrays(len(scenes))
        first = renderer.render(scenes, scene_index=si, heading_rad=heading, seeds=seeds).image.numpy().copy()
        same = all(np.array_equal(first, renderer.render(scenes, scene_index=si, heading_rad=heading, seeds=seeds).image.numpy()) for _ in range(3))
        row["bit_identical_run_to_run"] = bool(same)
        rows.append(row)
        if warp_mode is not None:
            wp.set_module_options({"deterministic": wp.DeterministicMode.NOT_GUARANTEED}, module=kernels)
    return rows


# --------------------------------------------------------------------------------------------
# Embree peer: the same rays, in numpy, against the same scene merged into one trimesh.

def fan_rays_numpy(renderer, scenes, scene_index: int, heading_rad: float, fan_first: int, fan_count: int):
    """Origins and directions [R, 3] of one view's rays, in the kernels' order and formula."""
    cfg = renderer.config
    h = cfg.altitude_m
    k = np.arange(fan_count)
    u = cfg.bin_window_m[0] + (k - fan_first + 0.5) * cfg.bin_size_m / cfg.rays_per_bin
    aim = np.sqrt(u * u + h * h) if cfg.range_mode == "ground" else u
    sin_dep = np.minimum(h / aim, 1.0)
    cos_dep = np.sqrt(1 - sin_dep**2)
    track = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    port = np.array([-math.sin(heading_rad), math.cos(heading_rad), 0.0])
    pings = -cfg.patch_size_m / 2 + cfg.pixel_size_m / 2 + np.arange(cfg.image_size) * cfg.pixel_size_m
    psi = math.radians(cfg.beam_width_horizontal_deg) * ((np.arange(cfg.along_track_rays) + 0.5) / cfg.along_track_rays - 0.5)
    origins = (port * -cfg.closest_range_m)[None, :] + pings[:, None] * track[None, :] + np.array([0, 0, h])
    horizontal = np.cos(psi)[:, None] * port + np.sin(psi)[:, None] * track  # [along, 3]
    directions = horizontal[:, None, :] * cos_dep[None, :, None] + np.array([0, 0, -1.0]) * sin_dep[None, :, None]
    o = np.broadcast_to(origins[:, None, None, :], (cfg.image_size, cfg.along_track_rays, fan_count, 3)).reshape(-1, 3)
    d = np.broadcast_to(directions[None], (cfg.image_size, cfg.along_track_rays, fan_count, 3)).reshape(-1, 3)
    return np.ascontiguousarray(o), np.ascontiguousarray(d)


def scene_trimesh(scenes, s: int):
    """Scene s of a batch (its BVH group: terrain and target) as one trimesh."""
    import trimesh

    points = scenes.mesh.points.numpy()
    faces = scenes.mesh.indices.numpy().reshape(-1, 3)
    mesh = trimesh.Trimesh(points, faces[scenes.mesh.groups.numpy() == s], process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def embree_peer(bench: Bench, views: int, seed: int) -> dict:
    """Embree (one thread per call, as trimesh drives it) against Warp on the CPU, same scenes and fans.

    Scene by scene, Embree's cast of a scene's views and Warp's render of the same views are timed
    back to back, so that a shared machine's drifting speed affects both alike (``warp_over_embree``).
    """
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    renderer = bench.renderer()
    scene_count = max(1, views // VIEWS_PER_SCENE)
    scenes = renderer.build_scenes(make_specs(scene_count, seed, bench.difficulty))
    si, heading, seeds = view_arrays(scene_count)
    fan_first, fan_count = renderer.fan_extent(scenes, si)
    total_rays = warp_rays = 0
    cast_s = build_s = warp_s = 0.0
    hits = 0
    for s in range(scene_count):
        mesh = scene_trimesh(scenes, s)
        t0 = time.perf_counter()
        intersector = RayMeshIntersector(mesh)
        intersector.intersects_first(np.zeros((1, 3)) + [0, -12, 3], np.array([[0, 1.0, -0.25]]))  # builds the BVH
        build_s += time.perf_counter() - t0
        mine = np.flatnonzero(si == s)
        for v in mine:
            o, d = fan_rays_numpy(renderer, scenes, s, float(heading[v]), int(fan_first[v]), int(fan_count[v]))
            t0 = time.perf_counter()
            tri = intersector.intersects_first(o, d)
            cast_s += time.perf_counter() - t0
            total_rays += len(o)
            hits += int((tri >= 0).sum())
        t0 = time.perf_counter()  # Warp, the same views, right after (compiled by the headline run)
        out = renderer.render(scenes, scene_index=si[mine], heading_rad=heading[mine], seeds=seeds[mine])
        bench.sync()
        warp_s += time.perf_counter() - t0
        warp_rays += out.ray_count
    return {
        "embree_views": int(len(si)),
        "embree_rays": total_rays,
        "embree_rays_per_s": total_rays / cast_s,
        "embree_views_per_s": len(si) / cast_s,
        "embree_build_s_per_scene": build_s / scene_count,
        "embree_hit_fraction": hits / total_rays,
        "embree_backend": "trimesh.ray.ray_pyembree (embreex), first hit, one thread",
        "warp_rays_per_s_paired": warp_rays / warp_s,
        "warp_over_embree": (warp_rays / warp_s) / (total_rays / cast_s),
    }


def _run_header(wp, device: str, args) -> dict:
    """Device, versions, commit, date, config, compile time and sonar settings of the run."""
    result = {
        "device_name": device_name(wp, device),
        "warp_version": wp.__version__,
        **provenance_record(device=str(device), argv=sys.argv),
        "config": {"views": args.views, "batch": args.batch, "seed": args.seed, "views_per_scene": VIEWS_PER_SCENE,
                   "difficulty": args.difficulty},
    }
    result["compile_s"] = compile_seconds(wp, device)
    if device.startswith("cuda"):
        result["copy_bytes_per_s"] = copy_bandwidth(wp, device)
    from sonarsim.world.scene import DIFFICULTIES

    cfg = DIFFICULTIES[args.difficulty].sonar_config()
    result["settings"] = {"rays_per_pixel": cfg.rays_per_pixel, "image_size": cfg.image_size,
                          "terrain_resolution_m": cfg.terrain_resolution_m, "physics": cfg.physics,
                          "physics_version": cfg.physics_version, "deterministic": cfg.deterministic}
    return result


def run_sweeps(bench, args, sweeps: dict, sweep_views: int, repeats: int, save) -> None:
    """The sweeps asked for, each saved as soon as it is done."""
    device = bench.device
    if "batch" in args.sweeps:
        sizes = [b for b in (6, 24, 96, 384, 1536, 4096) if b <= max(sweep_views, 6)]
        rows = []
        for b in [1] + sizes:
            row = bench.point(max(b, min(sweep_views, 4 * b)), b, args.seed, repeats, True)
            rows.append(row)
            print(f"batch {row['batch_views']}: {row['views_per_s']:.0f} views/s end to end, {row['render_views_per_s']:.0f} render", flush=True)
        sweeps["batch"] = rows
        save()
    if "rays" in args.sweeps:
        rows = []
        for rpb, along in ((1, 1), (2, 2), (4, 4), (8, 4)):
            row = bench.point(sweep_views, sweep_views, args.seed, repeats, False, rays_per_bin=rpb, along_track_rays=along)
            row["rays_per_pixel"] = rpb * along
            rows.append(row)
            print(f"rays/pixel {rpb * along}: {row['render_views_per_s']:.0f} views/s", flush=True)
        sweeps["rays"] = rows
        save()
    if "terrain" in args.sweeps:
        rows = []
        for res in (0.2, 0.1, 0.05, 0.025):
            row = bench.point(sweep_views, sweep_views, args.seed, repeats, False, terrain_resolution_m=res)
            row["terrain_resolution_m"] = res
            rows.append(row)
            print(f"terrain {res} m ({row['triangles_per_scene']:.0f} triangles): {row['render_views_per_s']:.0f} views/s", flush=True)
        sweeps["terrain"] = rows
        save()
    if "bvh" in args.sweeps:
        rows = []
        for name in ("sah", "median", "lbvh"):
            if name == "lbvh" and device == "cpu":
                continue
            row = bench.point(sweep_views, sweep_views, args.seed, repeats, False, bvh_constructor=name)
            row["bvh_constructor"] = name
            rows.append(row)
            print(f"bvh {name}: {row['render_views_per_s']:.0f} views/s, build {row['bvh_build_s_per_view'] * 1e3:.3f} ms/view", flush=True)
        sweeps["bvh"] = rows
        save()
    if "query" in args.sweeps and bench.difficulty == "physical":
        rows = []
        for name in ("bvh", "heightfield"):
            row = bench.point(sweep_views, sweep_views, args.seed, repeats, False, terrain_query=name)
            rows.append(row)
            print(f"terrain query {name}: {row['render_views_per_s']:.0f} views/s, {row['rays_per_s'] / 1e6:.2f} M rays/s", flush=True)
        sweeps["query"] = rows
        save()
    if "determinism" in args.sweeps:
        sweeps["determinism"] = determinism_sweep(bench, sweep_views, args.seed, repeats)
        for row in sweeps["determinism"]:
            if "error" in row:
                print(f"{row['mode']}: failed: {row['error']}", flush=True)
            else:
                print(f"{row['mode']}: {row['render_views_per_s']:.0f} views/s, bit-identical {row['bit_identical_run_to_run']}", flush=True)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.embree and importlib.util.find_spec("embreex") is None:  # before minutes of Warp's sweeps
        print("error: --embree needs embreex (trimesh's Embree backend): pip install -e \".[bench]\"", file=sys.stderr)
        return 2
    from sonarsim.dataset.hostpool import HostPool

    processes = args.host_processes if args.host_processes is not None else (min(os.cpu_count() or 1, 16) if args.device == "cuda" else 0)
    host = HostPool(processes)  # forked before Warp starts a thread or a device
    import warp as wp

    wp.config.log_level = logging.WARNING
    cache = tempfile.mkdtemp(prefix="warp-cache-")
    wp.config.kernel_cache_dir = cache  # an empty cache, so the first load measures a real compile
    wp.init()
    device = "cuda:0" if args.device == "cuda" else "cpu"
    if device.startswith("cuda") and not wp.is_cuda_available():
        print("error: --device cuda but no CUDA device is available", file=sys.stderr)
        host.close()
        return 2
    bench = Bench(wp, device, args.difficulty, host)
    repeats = 3 if device.startswith("cuda") else 1
    result = _run_header(wp, device, args)
    result["config"]["host_processes"] = processes
    print(f"{result['device_name']}: compile {result['compile_s']:.1f} s", flush=True)
    headline = bench.point(args.views, args.batch, args.seed, repeats, True)
    result.update(headline)
    print(f"headline ({headline['views']} views in launches of {headline['batch_views']}): "
          f"{headline['views_per_s']:.0f} views/s end to end, {headline['render_views_per_s']:.0f} views/s render only, "
          f"{headline['rays_per_s'] / 1e6:.2f} M rays/s ({headline['render_over_raycast']:.0%} of the terrain query's bare cast), "
          f"{headline['rays_per_view']:.0f} rays/view", flush=True)
    sweep_views = args.sweep_views or min(args.views, 4096)
    sweeps = {}
    result["sweeps"] = sweeps

    def save():
        if args.json:
            atomic_write_text(args.json, json.dumps(result, indent=1))

    save()
    run_sweeps(bench, args, sweeps, sweep_views, repeats, save)
    if args.embree:
        result["embree"] = embree_peer(bench, args.embree_views, args.seed)
        e = result["embree"]
        print(f"embree: {e['embree_rays_per_s'] / 1e6:.2f} M rays/s; Warp's render of the same views, timed beside it: "
              f"{e['warp_rays_per_s_paired'] / 1e6:.2f} M rays/s ({e['warp_over_embree']:.2f} x)", flush=True)
    if device.startswith("cuda"):
        result["device_memory_high_bytes"] = wp.get_mempool_used_mem_high(device)
    save()
    if args.json:
        print(f"wrote {args.json}")
    host.close()
    return 0

if __name__ == "__main__":
    sys.exit(main())
