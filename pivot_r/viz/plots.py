"""Matplotlib helpers the notebooks call: image grids with a world compass, primitive timelines, waypoint plots."""
from __future__ import annotations

import textwrap

import matplotlib.patheffects as pe
import matplotlib.pyplot as plt
import numpy as np

from pivot_r.core import primitives as prims
from pivot_r.dataset import waypoints as wp

PRIMITIVE_COLORS = dict(zip(prims.NAMES, plt.get_cmap("tab10").colors))
POLICY_COLORS = dict(zip(wp.POLICIES, plt.get_cmap("Dark2").colors))
_OUTLINE = [pe.withStroke(linewidth=2.5, foreground="black")]  # white text stays legible on any table


def _wrap(title: str, width_in: float, fontsize: float) -> str:
    """Wrap a title to the width of its axes (an average DejaVu Sans character is about 0.6 em wide)."""
    chars = max(8, int(width_in * 72 / (0.6 * fontsize)))
    return "\n".join(textwrap.wrap(title, chars)) if title else ""


def image_grid(images, titles=(), cols: int = 4, size: float = 2.6, suptitle: str | None = None,
               fontsize: float = 8, compass=None, cameras="policy"):
    """Show HxWx3 images in a grid; titles are wrapped to their image's width and given room, so none overlap.

    With `compass` (an env), each image gets the world x/y compass of its camera (`cameras`: one name for
    all images, or one per image, None for an image without compass)."""
    titles = list(titles) + [""] * (len(images) - len(titles))
    cameras = [cameras] * len(images) if cameras is None or isinstance(cameras, str) else list(cameras)
    wrapped = [_wrap(t, size * 0.95, fontsize) for t in titles]
    lines = max([w.count("\n") + 1 for w in wrapped if w] or [0])
    title_in = lines * fontsize * 1.35 / 72  # height the tallest title needs
    rows = int(np.ceil(len(images) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(size * cols, (size + title_in + 0.1) * rows + 0.4 * bool(suptitle)),
                             squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, img, title, camera in zip(axes.ravel(), images, wrapped, cameras):
        ax.imshow(img)
        ax.set_title(title, fontsize=fontsize)
        if compass is not None and camera is not None:
            camera_compass(ax, compass, camera)
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    return fig


def brightness_curve(ax, times, brightness, marks=(), key_light=None):
    """Mean image brightness over an episode, the frames shown marked; the key light's diffuse intensity (the
    light's own setting, 0-1) on a twin axis. Each axis is labelled as its legend entry is, in its line's colour."""
    bright_label, key_label = "mean image brightness (0-255)", "key light intensity (diffuse, 0-1)"
    ax.plot(times, brightness, color="tab:orange", lw=1.6, label=bright_label)
    for t in marks:
        ax.axvline(times[t], color="0.5", ls=":", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(bright_label, color="tab:orange", fontsize=8)
    if key_light is not None:
        twin = ax.twinx()
        twin.plot(times, key_light, color="tab:blue", lw=1, ls="--", label=key_label)
        twin.set_ylabel(key_label, color="tab:blue", fontsize=8)
        lines = ax.get_lines()[:1] + twin.get_lines()
        ax.legend(lines, [l.get_label() for l in lines], fontsize=7, loc="upper right")
    else:
        ax.legend(fontsize=7, loc="upper right")
    return ax


# --------------------------------------------------------------------------------------------- camera geometry
def _camera(env, camera: str):
    """World position, rotation (columns: image right, image up, backwards) and vertical fov (rad).

    A camera fixed in the world is read off the model, so this works before the first reset; a camera on a
    moving body (the wrist) is read off the simulator's last forward pass."""
    import mujoco  # here, not at the top: plotting a dataset needs no simulator

    m, d = env.model, env.data
    cam = m.camera(camera).id
    if m.cam_bodyid[cam] == 0 and m.cam_mode[cam] == mujoco.mjtCamLight.mjCAMLIGHT_FIXED:
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.cam_quat[cam])
        return m.cam_pos[cam].copy(), rot.reshape(3, 3), np.radians(m.cam_fovy[cam])
    return d.cam_xpos[cam].copy(), d.cam_xmat[cam].reshape(3, 3).copy(), np.radians(m.cam_fovy[cam])


def project(env, points, camera: str = "policy", width: int | None = None, height: int | None = None) -> np.ndarray:
    """Pixel coordinates (u right, v down; pixel centres at integers, as imshow draws) of world points in a
    camera's image: the pinhole model MuJoCo renders with (square pixels, `fovy` spans the image height)."""
    height = height or env.cfg.image_size
    width = width or height
    pos, rot, fovy = _camera(env, camera)
    f = height / 2 / np.tan(fovy / 2)
    p = (np.atleast_2d(points) - pos) @ rot  # camera frame: x right, y up, looking along -z
    depth = -p[:, 2]
    if np.any(depth <= 0):
        raise ValueError("a point lies behind the camera")
    return np.stack([width / 2 + f * p[:, 0] / depth - 0.5, height / 2 - f * p[:, 1] / depth - 0.5], axis=1)


def table_point(env, u: float, v: float, camera: str = "policy", width: int | None = None,
                height: int | None = None, z: float = 0.0) -> np.ndarray:
    """The world point on the plane at height `z` (the table top by default) seen at pixel (u, v)."""
    height = height or env.cfg.image_size
    width = width or height
    pos, rot, fovy = _camera(env, camera)
    f = height / 2 / np.tan(fovy / 2)
    ray = rot @ np.array([(u + 0.5 - width / 2) / f, -(v + 0.5 - height / 2) / f, -1.0])
    if ray[2] >= 0:
        raise ValueError(f"pixel ({u}, {v}) does not look down at the plane z = {z}")
    return pos + ray * (z - pos[2]) / ray[2]


# Where the compass starts, as fractions of the image (width, height), and how long its arrows are (m): on the
# table where objects and the arm are rarely drawn. Policy camera: near the robot on its left, outside the
# area objects are placed in. Overview camera: the free corner of the table in front of the robot.
COMPASS_ANCHORS = {"policy": ((0.17, 0.93), 0.07), "overview": ((0.42, 0.8), 0.15)}


def camera_compass(ax, env, camera: str = "policy", anchor=None, length: float | None = None,
                   color: str = "white", fontsize: float = 7):
    """Draw world +x ("far") and +y ("left") arrows on an image of `camera` shown in `ax`.

    The arrows start on the table at `anchor` (fractions of the image width and height; COMPASS_ANCHORS by
    default) and end where points `length` metres along world x and y project, so they show the world frame as
    the camera sees it, in perspective. The image size is read from the axes' image (datasets may store
    smaller frames). Returns the pixel positions of the origin and the two arrow tips."""
    if not ax.images:
        raise ValueError("camera_compass draws on an image: call ax.imshow(...) first")
    default_anchor, default_length = COMPASS_ANCHORS.get(camera, ((0.5, 0.9), 0.1))
    anchor, length = anchor or default_anchor, length or default_length
    h, w = ax.images[0].get_array().shape[:2]
    origin = table_point(env, anchor[0] * w, anchor[1] * h, camera, w, h)
    tips = project(env, [origin, origin + [length, 0, 0], origin + [0, length, 0]], camera, w, h)
    for tip, label in ((tips[1], "far +x"), (tips[2], "left +y")):
        ax.annotate("", xy=tip, xytext=tips[0], annotation_clip=False,
                    arrowprops=dict(arrowstyle="-|>", color=color, lw=1.6, shrinkA=0, shrinkB=0,
                                    path_effects=[pe.withStroke(linewidth=3, foreground="black")]))
        du, dv = tip - tips[0]
        if abs(du) > abs(dv):  # a sideways arrow: the label above its middle, so it stays inside the image
            at, ha, va = (tips[0] + tip) / 2 - [0, 0.02 * h], "center", "bottom"
        else:                  # an up or down arrow: the label beyond its head
            at, ha, va = tip + [0, np.sign(dv) * 0.02 * h], "center", ("bottom" if dv < 0 else "top")
        ax.text(at[0], at[1], label, color=color, fontsize=fontsize, ha=ha, va=va, path_effects=_OUTLINE)
    ax.set_xlim(-0.5, w - 0.5)  # annotations must not widen the view
    ax.set_ylim(h - 0.5, -0.5)
    return tips


# ------------------------------------------------------------------------------------------- primitive timelines
def primitive_timeline(ax, primitive: np.ndarray, plan, label: str = "", row: float = 0.0):
    """One horizontal bar per primitive segment at height `row`, coloured by primitive name; each colour
    change is a PAC frame. The caller labels the rows (`primitive_timelines` does several at once)."""
    primitive = np.asarray(primitive)
    edges = np.concatenate([[0], wp.pac_frames(primitive)])
    for start, end in zip(edges[:-1], edges[1:]):
        p = plan[int(primitive[start])]
        ax.barh(row, end - start, left=start, color=PRIMITIVE_COLORS[p.name], edgecolor="white", height=0.8)
        if end - start >= 4:
            ax.text((start + end) / 2, row, p.name, ha="center", va="center", fontsize=7)
    if label:
        ax.set_yticks([row], [label])
    return ax


def primitive_timelines(rows, width: float = 10.0, xlabel: str = "step"):
    """Stacked timelines in one axes: `rows` is a list of (label, primitive per step, plan), top to bottom."""
    fig, ax = plt.subplots(figsize=(width, 0.45 * len(rows) + 0.7))
    for i, (label, primitive, plan) in enumerate(rows):
        primitive_timeline(ax, primitive, plan, row=-i)
    ax.set_yticks([-i for i in range(len(rows))], [r[0] for r in rows])
    ax.set_xlabel(xlabel)
    ax.set_xlim(0, max(len(r[1]) for r in rows))
    names = sorted({p.name for _, primitive, plan in rows for p in (plan[int(i)] for i in np.unique(primitive))},
                   key=prims.NAMES.index)
    handles = [plt.Rectangle((0, 0), 1, 1, color=PRIMITIVE_COLORS[n]) for n in names]
    ax.legend(handles, names, fontsize=7, ncol=len(names), loc="lower center", bbox_to_anchor=(0.5, 1.0),
              frameon=False)
    fig.tight_layout()
    return fig, ax


# ----------------------------------------------------------------------------------------------- waypoint plots
def waypoint_policies(primitive: np.ndarray, state: np.ndarray, dt: float = wp.DEFAULT_DT,
                      thresholds: wp.WaypointThresholds = wp.DEFAULT_THRESHOLDS, cols: int = 3):
    """Small multiples, one panel per labelling policy: M_t against t and the diagonal M_t = t, with PAC's
    staircase in grey behind every other policy. Waypoint frames k are dots at (k, k), where the staircase
    meets the diagonal (left out for the dense `next` / `interval`); in the pac+rsc panel the frames RSC adds
    to PAC are stars, so what RSC contributes is visible even where its steps are short."""
    T = len(primitive)
    t = np.arange(T)
    rows = int(np.ceil(len(wp.POLICIES) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.7 * rows), sharex=True, sharey=True, squeeze=False)
    pac = wp.label("pac", primitive, state, dt, thresholds)
    pac_frames = set(np.unique(pac).tolist())
    for ax, policy in zip(axes.ravel(), wp.POLICIES):
        m = wp.label(policy, primitive, state, dt, thresholds)
        color = POLICY_COLORS[policy]
        ax.plot([0, T], [0, T], "k:", lw=0.8, label="M = t")
        if policy != "pac":
            ax.step(t, pac, where="post", color="0.75", lw=3, label="pac")
        ax.step(t, m, where="post", color=color, lw=1.4, label=policy)
        frames = np.unique(m)
        if len(frames) <= 20:
            ax.plot(frames, frames, "o", ms=4, color=color, mec="black", mew=0.4, label="waypoint frames")
        if policy == "pac+rsc":
            added = np.array([k for k in frames if k not in pac_frames])
            if len(added):
                ax.plot(added, added, "*", ms=11, color="tab:red", mec="black", mew=0.5, label="added by rsc")
        ax.set_title(f"{policy}: {len(frames)} waypoint frame{'s' if len(frames) != 1 else ''}", fontsize=9)
        ax.legend(fontsize=7, loc="lower right", frameon=False)  # below the diagonal: M_t > t leaves it empty
    for ax in axes.ravel()[len(wp.POLICIES):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("step t")
    for ax in axes[:, 0]:
        ax.set_ylabel("waypoint frame M_t")
    fig.tight_layout()
    return fig


def waypoint_kinds(primitive: np.ndarray, state: np.ndarray, plan, dt: float = wp.DEFAULT_DT,
                   thresholds: wp.WaypointThresholds = wp.DEFAULT_THRESHOLDS) -> dict[int, str]:
    """What happens at frames 1..T, for titling waypoint thumbnails: the text of the primitive completing there
    (PAC: "grasp the cola can"), "rest" or "gripper" (RSC: the hand comes to rest, the fingers start to move),
    "end" at the last frame; frames that are neither (`next`, `interval`) read "in <primitive name>"."""
    primitive = np.asarray(primitive)
    s = np.asarray(state, dtype=np.float64)
    T = len(primitive)
    pac, rsc = set(wp.pac_frames(primitive).tolist()), set(wp.rsc_frames(s, dt, thresholds).tolist())
    speed = np.linalg.norm(np.diff(s[:, :3], axis=0), axis=1)
    gripper = np.abs(np.diff(s[:, 6])) > thresholds.gripper_step(dt)
    kinds = {}
    for k in range(1, T + 1):
        words = []
        if k in pac:
            words.append(plan[int(primitive[k - 1])].text)
        if k in rsc and k < T:
            words.append("gripper" if gripper[k - 1] else "rest" if speed[k - 1] < thresholds.rest_step(dt) else "rsc")
        if k == T:
            words.append("end")
        kinds[k] = " + ".join(words) if words else f"in {plan[int(primitive[min(k, T - 1)])].name}"
    return kinds


FRAME_KIND_COLORS = {"PAC": "tab:blue", "RSC": "tab:red", "PAC + RSC": "tab:purple", "neither": "0.6"}


def _crop_around(image: np.ndarray, uv, fraction: float) -> np.ndarray:
    """A square of `fraction` of the image's height around pixel uv, moved inside the image where needed."""
    h, w = image.shape[:2]
    side = max(8, int(round(fraction * h)))
    u0 = int(np.clip(round(uv[0] - side / 2), 0, max(w - side, 0)))
    v0 = int(np.clip(round(uv[1] - side / 2), 0, max(h - side, 0)))
    return image[v0:v0 + side, u0:u0 + side]


def waypoint_frames_figure(rgb: np.ndarray, primitive: np.ndarray, state: np.ndarray, plan,
                           dt: float = wp.DEFAULT_DT, thresholds: wp.WaypointThresholds = wp.DEFAULT_THRESHOLDS,
                           max_cols: int = 8, policies=None, size: float = 1.55, zoom_env=None, zoom: float = 0.55,
                           title: str = ""):
    """Rows = labelling policies (`policies`, default all); columns = the distinct waypoint frames each policy
    trains toward, each titled with its frame index and what happens there (`waypoint_kinds`) and framed in the
    colour of what makes it an event (`FRAME_KIND_COLORS`: a PAC frame, an RSC frame, both, or neither).
    With `zoom_env` (an env whose policy camera took the frames), each thumbnail is cropped to a square of
    `zoom` of the image's height around the gripper (the state's grip site, projected): where PAC and RSC
    differ is mostly in the hand, which a whole frame shows too small. `title` goes above the colour legend."""
    policies = list(policies or wp.POLICIES)
    kinds = waypoint_kinds(primitive, state, plan, dt, thresholds)
    s = np.asarray(state, dtype=np.float64)
    pac, rsc = set(wp.pac_frames(np.asarray(primitive)).tolist()), set(wp.rsc_frames(s, dt, thresholds).tolist())
    fontsize = 7 if size < 2 else 8
    titles = {k: _wrap(f"{k}: {v}", size * 0.95, fontsize) for k, v in kinds.items()}
    lines = max(t.count("\n") + 1 for t in titles.values())
    top_in = 0.35 + 0.3 * bool(title)  # room for the legend (and the title above it)
    fig, axes = plt.subplots(len(policies), max_cols, squeeze=False,
                             figsize=(size * max_cols + 0.4, (size + lines * fontsize * 1.35 / 72) * len(policies) + top_in))
    h, w = rgb.shape[1:3]
    used = set()
    for row, policy in enumerate(policies):
        frames = np.unique(wp.label(policy, primitive, state, dt, thresholds))
        shown = frames
        if len(frames) > max_cols:  # "next" and "interval" have many: show an even subsample
            shown = frames[np.linspace(0, len(frames) - 1, max_cols).round().astype(int)]
        for col in range(max_cols):
            ax = axes[row, col]
            ax.set_xticks([])
            ax.set_yticks([])
            if col >= len(shown):
                ax.axis("off")
                continue
            k = int(shown[col])
            image = rgb[k]
            if zoom_env is not None:
                image = _crop_around(image, project(zoom_env, s[min(k, len(s) - 1), :3], "policy", w, h)[0], zoom)
            ax.imshow(image)
            ax.set_title(titles[k], fontsize=fontsize)
            kind = {(True, True): "PAC + RSC", (True, False): "PAC", (False, True): "RSC"}.get((k in pac, k in rsc),
                                                                                                 "neither")
            used.add(kind)
            for spine in ax.spines.values():
                spine.set_edgecolor(FRAME_KIND_COLORS[kind])
                spine.set_linewidth(3)
        note = f"{len(frames)} frame{'s' if len(frames) != 1 else ''}"
        if len(shown) < len(frames):
            note += f"\n({len(shown)} shown)"
        axes[row, 0].set_ylabel(f"{policy}\n{note}", fontsize=8)
    handles = [plt.Rectangle((0, 0), 1, 1, fc="none", ec=FRAME_KIND_COLORS[k], lw=3) for k in FRAME_KIND_COLORS if k in used]
    names = {"PAC": "PAC: a primitive completes", "RSC": "RSC: the hand rests or the fingers start to move",
             "PAC + RSC": "both", "neither": "neither (next / interval)"}
    height = fig.get_figheight()
    if title:
        fig.suptitle(title, fontsize=10, y=1 - 0.05 / height, va="top")
    fig.legend(handles, [names[k] for k in FRAME_KIND_COLORS if k in used], loc="upper center", ncol=len(used),
               fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1 - (top_in - 0.35) / height))
    fig.tight_layout(rect=(0, 0, 1, 1 - top_in / height))
    return fig


def segment_boxes(lengths: dict[str, list[int]], dt: float, title: str = "", size: tuple[float, float] = (8.0, 3.2)):
    """`segment_lengths` drawn: one box per primitive name, segment lengths in seconds, each box's count under
    its name."""
    names = list(lengths)
    fig, ax = plt.subplots(figsize=size)
    ax.boxplot([np.asarray(lengths[n]) * dt for n in names], patch_artist=True,
               boxprops=dict(facecolor="#9ecae1"), medianprops=dict(color="black", gid="median"))
    ax.set_xticks(range(1, len(names) + 1), [f"{n}\n(n={len(lengths[n])})" for n in names], fontsize=8)
    ax.set_xlabel("primitive")
    ax.set_ylabel("seconds per segment")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


def segment_lengths(demos) -> dict[str, list[int]]:
    """Length in steps of every primitive segment, grouped by primitive name (demos: load_demo dicts)."""
    out: dict[str, list[int]] = {}
    for d in demos:
        primitive, plan = d["primitive"], d["plan"]
        edges = np.concatenate([[0], wp.pac_frames(primitive)])
        for start, end in zip(edges[:-1], edges[1:]):
            out.setdefault(plan[int(primitive[start])].name, []).append(int(end - start))
    return out
