"""Body model speed on one core: joints only, contact-mesh skinning (forward and
forward+backward), full-mesh skinning. Run by hand:

    PYTHONPATH=. .venv/bin/python tests/bench/bench_body.py
"""
import time

import torch

from sketch2pose_addon.core.body_model import load_body


def timeit(fn, n=200, warm=10):
    for _ in range(warm):
        fn()
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e3


def main():
    torch.set_num_threads(1)
    t = time.perf_counter()
    body = load_body()
    load_ms = (time.perf_counter() - t) * 1e3
    t = time.perf_counter()
    _ = body.contact_geodesic_far
    far_ms = (time.perf_counter() - t) * 1e3
    go = (torch.randn(1, 3) * 0.3).requires_grad_(True)
    bp = (torch.randn(1, 63) * 0.3).requires_grad_(True)
    betas = torch.zeros(1, 10, requires_grad=True)

    def back(out):
        out.sum().backward()

    rows = [
        ("load_body()", load_ms),
        ("contact_geodesic_far unpack", far_ms),
        ("joints only, forward", timeit(lambda: body(go, bp, return_verts=False))),
        (f"contact mesh ({len(body.contact_vertices)} v), forward",
         timeit(lambda: body.contact_forward(go, bp))),
        ("contact mesh, forward+backward",
         timeit(lambda: back(body.contact_forward(go, bp, betas=betas)[0]))),
        (f"full mesh ({body.v_template.shape[0]} v), forward", timeit(lambda: body(go, bp))),
        ("full mesh, forward+backward", timeit(lambda: back(body(go, bp, betas=betas)[0]))),
    ]
    for name, ms in rows:
        print(f"{name:45s} {ms:8.2f} ms")


if __name__ == "__main__":
    main()
