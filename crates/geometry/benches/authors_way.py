"""The peer side of `cargo bench -p cordvip-geometry --bench geometry`.

Times the authors' way of computing the same things (as the project's notes
describe their code: a torch arg-max loop for farthest-point sampling, NumPy
brute force over all object x hand pairs for the contact map, k-NN PCA
normals) on the same sizes, so BENCHMARKS.md can give ratios from one
machine and one sitting. Written for this project from that description; it
shares no code with theirs.

Both peer kernels do a fixed amount of work whatever the points are, so
random clouds of the right size time them fairly.

Run from the repository root with the project venv:
    .venv/bin/python crates/geometry/benches/authors_way.py [--quick]
"""

import argparse
import statistics
import time

import numpy as np
import torch

HAND_SAMPLES = 17 * 1024
CLOUD_POINTS = 1024
NORMAL_NEIGHBOURS = 30
GAMMA, THETA = 1.0, 10.0


def fps_torch_argmax(points: torch.Tensor, n: int) -> torch.Tensor:
    """Greedy FPS from index 0, one arg-max per selected point."""
    chosen = torch.zeros(n, dtype=torch.long)
    nearest = torch.full((points.shape[0],), float("inf"))
    last = 0
    for i in range(1, n):
        nearest = torch.minimum(nearest, ((points - points[last]) ** 2).sum(-1))
        last = int(torch.argmax(nearest))
        chosen[i] = last
    return chosen


def pca_normals(points: np.ndarray, k: int) -> np.ndarray:
    """Unoriented normals: smallest eigenvector of each k-NN covariance."""
    d2 = ((points[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    neighbours = np.argpartition(d2, k - 1, axis=1)[:, :k]
    local = points[neighbours]
    local = local - local.mean(axis=1, keepdims=True)
    covariance = np.einsum("nki,nkj->nij", local, local) / k
    _, vectors = np.linalg.eigh(covariance)
    return vectors[:, :, 0]


def contact_map_brute_force(
    obj: np.ndarray, normals: np.ndarray, hand: np.ndarray
) -> np.ndarray:
    offsets = hand[None, :, :] - obj[:, None, :]
    distance = np.linalg.norm(offsets, axis=-1)
    alignment = np.abs(
        (offsets / (distance[..., None] + 1e-8) * normals[:, None, :]).sum(-1)
    )
    aligned = (np.exp(GAMMA * (1.0 - alignment)) * distance).min(axis=1)
    return 1.0 - 2.0 * (1.0 / (1.0 + np.exp(-THETA * aligned)) - 0.5)


def points_in_box(
    depth_m: np.ndarray, k: np.ndarray, base_from_camera: np.ndarray
) -> np.ndarray:
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth_m
    x = (u - k[0, 2]) * z / k[0, 0]
    y = (v - k[1, 2]) * z / k[1, 1]
    camera = np.stack([x, y, z], -1).reshape(-1, 3)
    camera = camera[camera[:, 2] > 0]
    base = camera @ base_from_camera[:3, :3].T + base_from_camera[:3, 3]
    lo, hi = np.array([-0.4, -0.7, 0.1]), np.array([0.1, -0.4, 0.51])
    return base[np.all((base >= lo) & (base <= hi), axis=1)]


def scene_cloud(
    depth_m: np.ndarray, k: np.ndarray, base_from_camera: np.ndarray
) -> torch.Tensor:
    pts = torch.from_numpy(
        points_in_box(depth_m, k, base_from_camera).astype(np.float32)
    )
    return pts[fps_torch_argmax(pts, CLOUD_POINTS)]


def timed(name: str, call, iterations: int) -> None:
    call()
    samples = []
    for _ in range(iterations):
        start = time.perf_counter()
        call()
        samples.append((time.perf_counter() - start) * 1e3)
    samples.sort()
    p99 = samples[min(len(samples) - 1, int(0.99 * len(samples)))]
    print(
        f"{name:<60} {statistics.median(samples):>9.3f} ms {p99:>9.3f} ms {iterations:>6}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="5 timed calls instead of 20"
    )
    args = parser.parse_args()
    iterations = 5 if args.quick else 20
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)

    hand_samples = torch.from_numpy(
        rng.uniform(-0.1, 0.1, (HAND_SAMPLES, 3)).astype(np.float32)
    )
    obj = rng.uniform(-0.05, 0.05, (CLOUD_POINTS, 3))
    hand = rng.uniform(-0.1, 0.1, (CLOUD_POINTS, 3))
    normals = pca_normals(obj, NORMAL_NEIGHBOURS)
    k = np.array([[600.5, 0, 328.8], [0, 601.0, 245.8], [0, 0, 1.0]])
    base_from_camera = np.eye(4)
    base_from_camera[:3, :3] = np.diag([1.0, -1.0, -1.0])
    # A table 1.1 m below the camera: about as many points in the box as the
    # Rust benchmark's scene.
    base_from_camera[:3, 3] = [-0.15, -0.55, 1.22]
    depth = np.full((480, 640), 1.1)
    in_box = len(points_in_box(depth, k, base_from_camera))

    print(
        f"{'kernel (the authors way, 1 thread)':<60} {'median':>12} {'p99':>12} {'iters':>6}"
    )
    timed(
        f"fps {HAND_SAMPLES} -> {CLOUD_POINTS} (torch arg-max loop)",
        lambda: fps_torch_argmax(hand_samples, CLOUD_POINTS),
        iterations,
    )
    timed(
        "contact map 1024x1024, normals given (NumPy brute force)",
        lambda: contact_map_brute_force(obj, normals, hand),
        iterations,
    )
    timed(
        "contact map 1024x1024, normals estimated k=30",
        lambda: contact_map_brute_force(obj, pca_normals(obj, NORMAL_NEIGHBOURS), hand),
        iterations,
    )
    timed(
        f"scene cloud 640x480 -> 1024 (NumPy crop + torch FPS, {in_box} in box)",
        lambda: scene_cloud(depth, k, base_from_camera),
        iterations,
    )


if __name__ == "__main__":
    main()
