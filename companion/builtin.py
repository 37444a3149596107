"""The built-in hydrothermal site: regenerate the shipped files, load them, plot them.

    python -m companion.builtin --write protocols/data     # regenerate hydrothermal_route.csv + _seabed.npz
    python -m companion.builtin --plot site.png            # 3-D route, plan view, depth/altitude vs time
    python -m companion.builtin --check                    # shipped files == seeded generator? (exit 1 if not)

The generator is `protocols.site` (pure, seeded); this module does the file I/O.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from protocols.route import Route, parse_route_csv
from protocols.site import (ROUTE_FILE, SEABED_FILE, SITE_SEED, VENT_XY, Seabed, builtin_route_text,
                            builtin_seabed, hydrothermal_route, hydrothermal_seabed)

log = logging.getLogger(__name__)

def load_builtin_route() -> Route:
    """The shipped 215-point hydrothermal route."""
    return parse_route_csv(builtin_route_text(), source="builtin:hydrothermal")


def load_builtin_seabed() -> Seabed:
    """The shipped seabed the route was planned over (same as `protocols.site.builtin_seabed`)."""
    return builtin_seabed()


def generate(seed: int = SITE_SEED) -> tuple[Route, Seabed]:
    seabed = hydrothermal_seabed(seed)
    return hydrothermal_route(seabed, seed=seed), seabed


def write_site(directory: Path, seed: int = SITE_SEED) -> list[Path]:
    route, seabed = generate(seed)
    directory.mkdir(parents=True, exist_ok=True)
    route_path, seabed_path = directory / ROUTE_FILE, directory / SEABED_FILE
    route_path.write_text(route.to_csv(), encoding="utf-8")
    seabed_path.write_bytes(seabed.to_npz_bytes())
    return [route_path, seabed_path]


def shipped_matches_generator(seed: int = SITE_SEED) -> list[str]:
    """Differences between the shipped files and the seeded generator (empty when they agree)."""
    route, seabed = generate(seed)
    problems = []
    if builtin_route_text() != route.to_csv():
        problems.append(f"{ROUTE_FILE} differs from hydrothermal_route(seed={seed})")
    shipped = load_builtin_seabed()
    if not all(np.array_equal(getattr(shipped, k), getattr(seabed, k)) for k in ("x", "y", "depth")):
        problems.append(f"{SEABED_FILE} differs from hydrothermal_seabed(seed={seed})")
    return problems


def plot_site(route: Route, seabed: Seabed, out: Path) -> None:
    """3-D route over the seabed, plan view with the vent, depth and altitude against time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 10))
    X, Y = np.meshgrid(seabed.x, seabed.y, indexing="ij")
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    ax3.plot_surface(Y, X, -seabed.depth, cmap="copper", linewidth=0, alpha=0.6, rstride=2, cstride=2)
    ax3.plot(route.y, route.x, -route.z, "b-", lw=1.5)
    ax3.scatter(route.y, route.x, -route.z, s=4, c="navy")
    ax3.set(xlabel="east y [m]", ylabel="north x [m]", zlabel="-depth [m]", title="route over the seabed")
    ax3.view_init(elev=28, azim=-125)

    axp = fig.add_subplot(2, 2, 2)
    cs = axp.contourf(Y, X, seabed.depth, levels=30, cmap="copper_r")
    fig.colorbar(cs, ax=axp, label="seabed depth [m]")
    axp.plot(route.y, route.x, "b.-", ms=3, lw=0.8, label=f"route ({route.n} points)")
    axp.plot(route.y[0], route.x[0], "go", label="release")
    axp.plot(VENT_XY[1], VENT_XY[0], "r*", ms=14, label="active vent")
    axp.set(xlabel="east y [m]", ylabel="north x [m]", title="plan view", aspect="equal")
    axp.legend(loc="best", fontsize=8)

    altitude = seabed.altitude(route.x, route.y, route.z)
    axd = fig.add_subplot(2, 2, 3)
    axd.plot(route.t, route.z, "b.-", ms=3, label="route depth")
    axd.plot(route.t, seabed.depth_at(route.x, route.y), "-", color="saddlebrown", label="seabed below")
    axd.invert_yaxis()
    axd.set(xlabel="t [s]", ylabel="depth [m]", title="depth and altitude")
    axa = axd.twinx()
    axa.plot(route.t, altitude, "g-", lw=0.8, label="altitude")
    axa.set_ylabel("altitude [m]", color="g")
    axd.legend(loc="lower left", fontsize=8)

    axh = fig.add_subplot(2, 2, 4)
    axh.plot(route.t, route.yaw_deg, "m.-", ms=3, label="yaw (unwrapped)")
    speed = np.linalg.norm(np.diff(route.positions, axis=0), axis=1) / np.diff(route.t)
    axs = axh.twinx()
    axs.step(route.t[1:], speed, "k-", lw=0.7, where="pre", label="speed")
    axs.set_ylabel("segment speed [m/s]")
    axh.set(xlabel="t [s]", ylabel="yaw [deg]", title="heading and speed")
    axh.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m companion.builtin", description=__doc__.splitlines()[0])
    parser.add_argument("--write", metavar="DIR", type=Path, help="regenerate the shipped files into DIR")
    parser.add_argument("--plot", metavar="PNG", type=Path, help="plot the route over the seabed")
    parser.add_argument("--check", action="store_true", help="verify the shipped files match the generator")
    parser.add_argument("--seed", type=int, default=SITE_SEED)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not (args.write or args.plot or args.check):
        parser.error("give --write DIR, --plot PNG and/or --check")
    try:
        if args.write:
            for path in write_site(args.write, args.seed):
                log.info("wrote %s", path)
        if args.plot:
            route, seabed = generate(args.seed)
            plot_site(route, seabed, args.plot)
            log.info("wrote %s", args.plot)
    except OSError as e:
        print(f"companion.builtin: cannot write {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    if args.check:
        problems = shipped_matches_generator(args.seed)
        for p in problems:
            print(f"companion.builtin: {p}", file=sys.stderr)
        if problems:
            return 1
        log.info("shipped files match the seeded generator")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
