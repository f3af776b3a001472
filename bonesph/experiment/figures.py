"""The run's pictures: force-displacement curve, compaction contour maps, the video of the
coronal slice, and the demo's side-by-side comparison. All written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bonesph.io.atomic import atomic_path

__all__ = ["plot_force_curve", "plot_compaction_map", "write_video", "plot_comparison", "COMPACTION_LIMIT"]

#: colour range of the compaction maps: +- this relative-density change [-]
COMPACTION_LIMIT = 0.3


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, dpi: int = 120) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)


def plot_force_curve(path: Path, displacement, force, processed: dict, *, title: str) -> None:
    """Force vs indenter displacement, with the re-zeroing point and the 1 mm samples."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.plot(displacement, force, lw=1.2, color="C0", label="simulation")
    d0 = processed.get("zero_at_displacement_mm")
    if d0 is not None:
        ax.axvline(d0, color="0.6", lw=0.8, ls="--", label=f"F = {processed['zero_force_n']:g} N (D = 0)")
        pts = processed["forces_at_mm"]
        if pts:
            ax.plot([d0 + p["displacement_mm"] for p in pts], [p["force_n"] for p in pts], "o", ms=4, color="C3",
                    label="every 1 mm after re-zeroing")
    ax.set(xlabel="indenter displacement past the open face [mm]", ylabel="force [N]", title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_phase_curves(path: Path, log: dict, segments: list[dict], *, title: str) -> None:
    """A run in phases: the axial force and the torque against time, each phase shaded and
    named, and the force against the depth (every phase in its own colour)."""
    plt = _plt()
    t = np.asarray(log["time_s"], float) * 1e3
    f = np.asarray(log["force_N"], float)
    tq = np.asarray(log["torque_Nmm"], float)
    d = np.asarray(log["displacement_mm"], float)
    seg = np.asarray(log["segment"], np.int64)
    fig, axs = plt.subplots(3, 1, figsize=(7.2, 8.6))
    for k, s in enumerate(segments):
        rows = np.flatnonzero(seg == s["segment"])
        if not rows.size:
            continue
        c = f"C{s['phase'] % 10}"
        for ax in axs[:2]:
            ax.axvspan(t[rows[0]], t[rows[-1]], color=c, alpha=0.08, lw=0)
        if k == 0 or s["phase"] != segments[k - 1]["phase"]:
            axs[0].text(t[rows[0]], 1.0, f" {s['kind']}", transform=axs[0].get_xaxis_transform(), fontsize=7,
                        va="top", color=c)
        axs[2].plot(d[rows], f[rows], lw=1.0, color=c, label=s["label"] if rows.size > 1 and k < 12 else None)
    axs[0].plot(t, f, lw=1.0, color="k")
    axs[0].axhline(0, color="0.6", lw=0.6)
    axs[0].set(ylabel="axial force [N]\n(+ the bone pushes back)", title=title)
    axs[1].plot(t, tq, lw=1.0, color="C3")
    axs[1].axhline(0, color="0.6", lw=0.6)
    axs[1].set(xlabel="time [ms]", ylabel="torque about the axis [N mm]")
    axs[2].axhline(0, color="0.6", lw=0.6)
    axs[2].set(xlabel="tip depth below the open face [mm]", ylabel="axial force [N]")
    axs[2].legend(fontsize=7, ncol=2)
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _map(ax, delta_xz: np.ndarray, extent, limit: float):
    """One contour map of a coronal slice [z, x] (NaN = indenter)."""
    levels = np.linspace(-limit, limit, 13)
    z = np.clip(delta_xz, -limit, limit)
    nz, nx = delta_xz.shape
    x0, x1, z0, z1 = extent
    xs = np.linspace(x0, x1, nx, endpoint=False) + 0.5 * (x1 - x0) / nx
    zs = np.linspace(z0, z1, nz, endpoint=False) + 0.5 * (z1 - z0) / nz
    ax.set_facecolor("0.55")  # the indenter (masked voxels) shows grey
    cs = ax.contourf(xs, zs, np.ma.masked_invalid(z), levels=levels, cmap="RdBu_r", extend="both")
    ax.contour(xs, zs, np.ma.masked_invalid(z), levels=levels[::2], colors="k", linewidths=0.3)
    ax.set_xlim(x0, x1)
    ax.set_ylim(z1, z0)
    ax.set_aspect("equal")
    return cs


def plot_compaction_map(path: Path, delta_xz: np.ndarray, extent, *, title: str, limit: float = COMPACTION_LIMIT):
    """Contour map of the relative-density change on the coronal slice."""
    plt = _plt()
    nz, nx = delta_xz.shape
    aspect = (extent[3] - extent[2]) / (extent[1] - extent[0])
    fig, ax = plt.subplots(figsize=(4.6, min(9.0, 1.0 + 3.6 * aspect)))
    cs = _map(ax, delta_xz, extent, limit)
    fig.colorbar(cs, ax=ax, label="relative density change [-]", shrink=0.8)
    ax.set(xlabel="x [mm]", ylabel="z [mm] (indentation axis)")
    fig.suptitle(title, fontsize=9)  # over the colour bar too: a case's name is wider than the map
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


#: frames per second of the videos: with a frame every 0.5 mm (output.frame_mm), a 10 mm
#: run lasts 5 s, slow enough to follow the bolus grow
VIDEO_FPS = 4


def ffmpeg_executable() -> str | None:
    """An ffmpeg program: imageio-ffmpeg's (the optional extra ``video``) or one on the
    PATH; None when there is neither (the videos are then GIFs). bonesph runs it as a
    separate program: the ffmpeg builds are GPL, so it is never a required dependency."""
    import shutil

    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def _frame_images(frames, depths, forces, extent, title, limit):
    plt = _plt()
    aspect = (extent[3] - extent[2]) / (extent[1] - extent[0])
    for f, d, force in zip(frames, depths, forces):
        fig, ax = plt.subplots(figsize=(3.6, min(7.0, 0.8 + 2.8 * aspect)))
        cs = _map(ax, f, extent, limit)
        fig.colorbar(cs, ax=ax, shrink=0.8, label="density change [-]")
        label = f"depth {d:.2f} mm" + (f", force {force:.1f} N" if force is not None else "")
        ax.set(xlabel="x [mm]", ylabel="z [mm]")
        ax.set_title(f"{title}\n{label}", fontsize=8)
        fig.tight_layout()
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        plt.close(fig)
        yield img[: img.shape[0] // 2 * 2, : img.shape[1] // 2 * 2]  # even sizes for yuv420p


def write_video(path: Path, frames: list[np.ndarray], depths: list[float], extent, *, title: str,
                forces: list[float] | None = None, limit: float = COMPACTION_LIMIT, fps: int = VIDEO_FPS,
                fmt: str | None = None) -> Path | None:
    """The video of the coronal compaction slice over the run: ``path`` with suffix .mp4
    (H.264 through ffmpeg, :func:`ffmpeg_executable`) or, without ffmpeg, .gif (Pillow).
    Each frame shows the depth and the force; the indenter is the masked (grey) region.

    Args:
        path: the video's name; its suffix is replaced by the format's.
        fmt: 'mp4' or 'gif' (None: mp4 when ffmpeg is there).

    Returns:
        The file written (None without frames).
    """
    import subprocess

    if not frames:
        return None
    ffmpeg = ffmpeg_executable() if fmt in (None, "mp4") else None
    if fmt == "mp4" and ffmpeg is None:
        raise RuntimeError("no ffmpeg for an MP4: pip install 'bonesph[video]' or put ffmpeg on the PATH")
    forces = forces if forces is not None else [None] * len(frames)
    images = list(_frame_images(frames, depths, forces, extent, title, limit))
    if ffmpeg is not None:
        out = Path(path).with_suffix(".mp4")
        h, w = images[0].shape[:2]
        with atomic_path(out) as tmp:
            cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
                   "-r", str(fps), "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18",
                   "-movflags", "+faststart", str(tmp)]
            proc = subprocess.run(cmd, input=b"".join(np.ascontiguousarray(im[:h, :w]).tobytes() for im in images),
                                  capture_output=True)
            if proc.returncode != 0:
                raise RuntimeError(f"ffmpeg failed: {proc.stderr.decode(errors='replace')[-400:]}")
        return out
    from PIL import Image

    out = Path(path).with_suffix(".gif")
    pics = [Image.fromarray(im) for im in images]
    with atomic_path(out) as tmp:
        pics[0].save(tmp, format="GIF", save_all=True, append_images=pics[1:], duration=int(1000 / fps), loop=0)
    return out


def plot_comparison(path: Path, runs: list[dict]) -> None:
    """The demo's figure: both force curves, and each run's final compaction map.

    Args:
        runs: dicts with 'label', 'displacement', 'force', 'delta_xz', 'extent'.
    """
    plt = _plt()
    fig = plt.figure(figsize=(12, 5.2))
    gs = fig.add_gridspec(1, 1 + len(runs), width_ratios=[1.6] + [1] * len(runs))
    ax = fig.add_subplot(gs[0])
    for k, r in enumerate(runs):
        ax.plot(r["displacement"], r["force"], color=f"C{k}", label=r["label"])
    ax.set(xlabel="indenter displacement past the open face [mm]", ylabel="force [N]",
           title="force-displacement")
    ax.grid(alpha=0.3)
    ax.legend()
    cs = None
    for k, r in enumerate(runs):
        a = fig.add_subplot(gs[k + 1])
        cs = _map(a, r["delta_xz"], r["extent"], COMPACTION_LIMIT)
        a.set(title=f"{r['label']}: compaction\nat {r['depth']:.1f} mm", xlabel="x [mm]",
              ylabel="z [mm]" if k == 0 else None)
    if cs is not None:
        fig.colorbar(cs, ax=fig.axes[1:], label="relative density change [-]", shrink=0.8)
    _save(fig, path)
    plt.close(fig)
