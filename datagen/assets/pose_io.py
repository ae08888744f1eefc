"""Pose files, posed-mesh writers and the ``datagen pose`` command.

``POSE.json`` (the format of ../shared/oracle): an object mapping joint names, or
``"#<gltf node index>"``, to a local rotation quaternion ``[qw, qx, qy, qz]`` applied on top of
the joint's **scene-graph rest** rotation (``node.rotation := node.rotation * q``), plus an
optional ``"root_translation": [x, y, z]`` added to the root joints' local translation.
Poses read from it are therefore skinned with ``character_pose_globals(..., rest="scene")``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from ..errors import AssetError, ConfigError
from ..geometry.sampling import vertex_normals
from .motion import Pose

# a pose file is a few kB; refuse anything absurd before reading it
MAX_POSE_BYTES = 16 << 20
MESH_EXTENSIONS = (".ply", ".obj", ".glb", ".npz")


def _joint_lookup(character) -> dict[str, int]:
    """Name -> joint index, with ``#<node index>`` aliases for every joint."""
    table = {f"#{int(n)}": i for i, n in enumerate(np.asarray(character.joint_nodes).tolist())}
    table.update({name: i for i, name in enumerate(character.joint_names)})  # names win
    return table


def _vector(path, key: str, value, size: int) -> np.ndarray:
    """A finite float vector of length ``size`` from JSON, or an AssetError naming ``key``."""
    if not isinstance(value, list) or len(value) != size or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
        raise AssetError(path, f"{key!r} must be a list of {size} numbers, got {value!r}")
    out = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise AssetError(path, f"{key!r} has non-finite values: {value!r}")
    return out


def parse_pose(data, character, path=None) -> Pose:
    """Pose from an already-decoded POSE.json object (see module docstring) -> Pose with p = 1.

    Unlisted joints keep identity; quaternions are normalized (a zero quaternion is an error).
    """
    if not isinstance(data, dict):
        raise AssetError(path, f"a pose file must hold a JSON object, got {type(data).__name__}")
    k = character.n_joints
    rotations = np.zeros((1, k, 4))
    rotations[..., 0] = 1.0
    root_translation = np.zeros((1, 3))
    lookup = _joint_lookup(character)
    for key, value in data.items():
        if key == "root_translation":
            root_translation[0] = _vector(path, key, value, 3)
            continue
        if key not in lookup:
            raise AssetError(path, f"unknown joint {key!r} for character {character.name!r} "
                                   f"(expected one of its {k} joint names or '#<node index>')")
        q = _vector(path, key, value, 4)
        norm = float(np.linalg.norm(q))
        if norm < 1e-8:
            raise AssetError(path, f"quaternion of joint {key!r} is zero: {value!r}")
        rotations[0, lookup[key]] = q / norm
    return Pose(rotations=rotations, root_translation=root_translation)


def read_pose_json(path: str | os.PathLike, character) -> Pose:
    """Read POSE.json for ``character`` -> Pose (p = 1), for ``rest="scene"`` skinning.

    An unknown joint name, a malformed value, or a non-JSON file is an ``AssetError`` naming it.
    """
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_POSE_BYTES:
        raise AssetError(path, f"pose file is {size} bytes, more than the {MAX_POSE_BYTES} allowed")
    try:
        data = json.loads(path.read_text(encoding="utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        raise AssetError(path, f"not a JSON pose file: {e}") from None
    return parse_pose(data, character, path)


def _reject_constant(name: str):
    raise ValueError(f"{name} is not allowed in a pose file")


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
               normals: np.ndarray | None = None) -> None:
    """Write a posed mesh, vertex order kept.

    vertices : (v, 3) float, faces : (f, 3) int, normals : (v, 3) float or None.
    ``.npz``: ``vertices`` (v, 3) float64, ``faces`` (f, 3) int32, ``normals`` (v, 3) float64
    (zeros when not given); ``.ply`` / ``.obj`` / ``.glb`` via trimesh (no vertex merging).
    """
    path = Path(path)
    ext = path.suffix.lower()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    n = np.zeros_like(v) if normals is None else np.asarray(normals, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or n.shape != v.shape:
        raise ValueError(f"vertices must be (v, 3) and normals the same shape, got {v.shape}, {n.shape}")
    if ext == ".npz":
        np.savez(path, vertices=v, faces=f, normals=n)
        return
    if ext not in MESH_EXTENSIONS:
        raise ConfigError(f"output {str(path)!r}: extension {ext or '(none)'!r} not supported; "
                          f"expected one of {', '.join(MESH_EXTENSIONS)}")
    import trimesh

    mesh = trimesh.Trimesh(vertices=v, faces=f, vertex_normals=n if normals is not None else None,
                           process=False, validate=False)
    mesh.export(path)


def motion_pose(character, ref: str, frame: int | None = None, time: float | None = None) -> tuple[Pose, str]:
    """One pose of clip ``ref`` (``FILE`` or ``FILE#CLIP``: BVH, glTF / VRM / VRMA animation, FBX take) on
    ``character`` at ``frame`` (default 0) or ``time`` (the clip's own seconds, evaluated with
    its interpolation; BVH: slerp between frames) -> (Pose for ``rest="bind"``, description).

    The character's own clip (same file bytes) applies directly with its own placement; any
    other clip is retargeted (root translation dropped). Out-of-range frames or times are
    ``ConfigError``s.
    """
    from ..constants import KEY_TIME_TOL
    from .bvh import read_bvh
    from .clips import (clip_motion, clip_pose, find_clip, is_clip_file, motion_at_times, read_clip_file,
                        sample_clip, split_clip_ref)
    from .retarget import retarget

    path, selector = split_clip_ref(ref)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"--motion {ref}: no such file")
    if not is_clip_file(path):
        if selector is not None:
            raise ConfigError(f"--motion {ref}: a BVH file holds one clip; name the file alone")
        motion = read_bvh(path)
        if time is not None:
            last = (motion.n_frames - 1) * motion.frame_time
            if not -KEY_TIME_TOL <= time <= last + KEY_TIME_TOL:
                raise ConfigError(f"--time {time:g}: {ref} spans 0..{last:g} s")
            return retarget(motion_at_times(motion, [time]), character, frames=[0]), f"{ref} at {time:g} s"
        frame = 0 if frame is None else frame
        if not 0 <= frame < motion.n_frames:
            raise ConfigError(f"--frame {frame}: {ref} has frames 0..{motion.n_frames - 1}")
        return retarget(motion, character, frames=[frame]), f"{ref} frame {frame}"
    info = find_clip(read_clip_file(path).clips, selector, path)
    name = f"{Path(path).name}#{info.ident}"
    if time is None:
        frame, n = 0 if frame is None else frame, info.n_frames()
        if not 0 <= frame < n:
            raise ConfigError(f"--frame {frame}: {name} has frames 0..{n - 1} at {info.rate():g} fps")
        times, what = info.frame_times([frame]), f"{name} frame {frame}"
    else:
        if not info.start - KEY_TIME_TOL <= time <= info.end + KEY_TIME_TOL:
            raise ConfigError(f"--time {time:g}: {name} spans {info.start:g}..{info.end:g} s")
        times, what = np.array([time]), f"{name} at {time:g} s"
    samples = sample_clip(path, str(info.index), times=times)
    if samples.file.sha256 == character.sha256:
        return clip_pose(character, samples), what + " (own clip)"
    return retarget(clip_motion(samples), character, frames=[0]), what + " (retargeted)"


def cmd_pose(args) -> int:
    """``datagen pose CHARACTER (--motion FILE[#CLIP] [--frame N | --time S] | --pose POSE.json)
    [--skinning lbs|dqs] -o OUT``.

    Writes the posed mesh in the character's merged vertex order and world coordinates
    (glTF: scene world space, Y up, file units; a VRM 0.x avatar turned to face +Z, as
    ``vrm.turn_character`` reads it). CHARACTER is a .glb / .gltf / .vrm / .fbx file; a .vrma
    clip (VRM animation) drives it through both humanoid maps. ``--pose`` also takes the JSON inline.
    """
    from ..geometry.skinning import character_pose_globals, dqs, lbs, skin_matrices
    from .loader import load_character

    out = Path(args.out)
    if out.suffix.lower() not in MESH_EXTENSIONS:
        raise ConfigError(f"-o {args.out!r}: expected a file ending in {', '.join(MESH_EXTENSIONS)}")
    character = load_character(args.character)
    if args.pose is not None:
        if args.frame is not None or args.time is not None:
            raise ConfigError("--frame and --time go with --motion, not --pose")
        if args.pose.lstrip().startswith("{"):
            try:
                data = json.loads(args.pose, parse_constant=_reject_constant)
            except ValueError as e:
                raise ConfigError(f"--pose: inline JSON does not parse: {e}") from None
            pose = parse_pose(data, character, "--pose")
        else:
            pose = read_pose_json(args.pose, character)
        rest, what = "scene", "pose file"
    else:
        pose, what = motion_pose(character, args.motion, args.frame, args.time)
        rest = "bind"
    mats = skin_matrices(character_pose_globals(character, pose, rest=rest), character.inverse_bind)[0]
    skin = {"lbs": lbs, "dqs": dqs}[args.skinning]
    normals = vertex_normals(character.vertices, character.faces)
    verts, nrm = skin(character.vertices, character.skin_joints, character.skin_weights, mats, normals=normals)
    if not np.all(np.isfinite(verts)):
        raise AssetError(character.source, "skinning produced non-finite vertices")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_mesh(out, verts, character.faces, nrm)
    print(f"wrote {out} ({len(verts)} vertices, {len(character.faces)} faces, {args.skinning}; {what})",
          file=sys.stderr)
    return 0
