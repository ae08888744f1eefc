"""The child-process side of the ufbx readers (``fbx.py`` characters, ``clips.py`` takes).

``open_scene`` loads an FBX with the readers' conversion (meters, right-handed +Y up, geometry
modified) and returns it with a keep-alive list: the ufbx binding crashes when an element
outlives its scene or the garbage collector frees them in the wrong order, so the collector is
off and every list and element read stays referenced until the child leaves with ``os._exit``.
A file ufbx refuses ends the child with one line on stderr (the parent reports it).
"""

from __future__ import annotations

import os
import sys


def open_scene(src: str, ignore_animation: bool):  # pragma: no cover - runs in the child process
    """-> (ufbx scene, keep-alive list, ``items(list)``: a ufbx list materialized once and kept)."""
    import gc
    gc.disable()  # ufbx objects must not be collected while the scene is alive
    import ufbx
    try:
        scene = ufbx.load_file(src, target_unit_meters=1.0, target_axes=ufbx.axes_right_handed_y_up,
                               space_conversion=ufbx.SpaceConversion.MODIFY_GEOMETRY,
                               load_external_files=False, ignore_embedded=True, ignore_animation=ignore_animation,
                               file_format=ufbx.FileFormat.FBX, no_format_from_content=False)
    except Exception as e:  # ufbx.UfbxError and friends: a one-line reason for the parent
        sys.stderr.write(f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}\n")
        sys.stderr.flush()
        os._exit(3)
    keep = [scene]

    def items(lst) -> list:
        keep.append(lst)
        out = list(lst)
        keep.extend(out)
        return out

    return scene, keep, items
