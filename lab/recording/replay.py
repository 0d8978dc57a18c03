"""``python app.py --replay PATH``: serve a recording's scene with viser's own player.

Only the standard library and viser's prebuilt client are used (no simulation stack), so a
replay starts in a second. A recording without ``scene.viser`` (a hard-killed session) gets
one rebuilt from its signal log first (``lab.recording.reconstruct``, which does import the
robot model and MuJoCo, for the kinematics). The page is
``/?playbackPath=/recording.viser`` (viser's client plays a serialized scene with a
timeline).
"""

from __future__ import annotations

from pathlib import Path

import viser


def replay(path: Path, host: str, port: int) -> None:
    """Serve a recording's ``scene.viser`` with viser's own client page and timeline."""
    import functools
    import http.server
    import shutil
    import tempfile

    scene = Path(path) / "scene.viser"
    if (Path(path) / "signals.mcap").is_file():
        from lab.recording.signals import repair_signals

        if repair_signals(Path(path) / "signals.mcap") is not None:
            print(f"{path}: signals.mcap was cut short; rewrote it with its index", flush=True)
    if not scene.is_file():
        if not (Path(path) / "signals.mcap").is_file():
            raise ValueError(f"{path}: no scene.viser or signals.mcap here (is it a recording?)")
        from lab.recording.reconstruct import reconstruct

        print(f"{path}: no scene.viser (the session was killed?): rebuilding it from "
              "signals.mcap", flush=True)  # fmt: skip
        try:
            reconstruct(Path(path))
        except OSError as e:  # e.g. a read-only recording directory
            raise ValueError(f"{path}: cannot write the rebuilt scene.viser ({e})") from e
    client = Path(viser.__file__).parent / "client" / "build"
    root = Path(tempfile.mkdtemp(prefix="alma_replay_"))
    shutil.copytree(client, root, dirs_exist_ok=True)
    shutil.copy(scene, root / "recording.viser")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(root))
    httpd = http.server.ThreadingHTTPServer((host, port), handler)
    print(
        f"replaying {path}: open http://localhost:{port}/?playbackPath=/recording.viser", flush=True
    )
    try:
        httpd.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        httpd.server_close()
