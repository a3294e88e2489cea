"""posepipe's iceoryx2 config for Python programs, by the rule its processes follow
(shared/ipc/src/bus.rs, `iceoryx2_config`): the file $POSEPIPE_ICEORYX2_CONFIG names, else
iceoryx2's defaults with this user's own private registry folder and file prefix. The camera
publishers and the results subscriber import it from here."""

import os
import stat

import iceoryx2 as iox2


def iceoryx2_config():
    """The iceoryx2 config posepipe's processes use (posepipe_ipc::bus::iceoryx2_config):
    $POSEPIPE_ICEORYX2_CONFIG, else iceoryx2's defaults with this user's own private folder
    ($XDG_RUNTIME_DIR/posepipe, else $TMPDIR or /tmp, posepipe-<uid>) and prefix pp<uid>_."""
    path = os.environ.get("POSEPIPE_ICEORYX2_CONFIG")
    if path:
        return iox2.config.from_file(iox2.FilePath.new(path))
    uid = os.geteuid()
    absolute = lambda name: os.environ.get(name) if os.path.isabs(os.environ.get(name, "")) else None
    runtime = absolute("XDG_RUNTIME_DIR")
    if runtime:
        root = os.path.join(runtime, "posepipe")
    else:
        root = os.path.join(absolute("TMPDIR") or "/tmp", f"posepipe-{uid}")
    try:
        os.mkdir(root, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(root)
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != uid or st.st_mode & 0o077:
        raise SystemExit(f"{root}: not a private folder of this user; remove it, or name a "
                         "config with POSEPIPE_ICEORYX2_CONFIG")
    config = iox2.config.default()
    config.global_cfg.root_path = iox2.Path.new(root + "/")
    config.global_cfg.prefix = iox2.FileName.new(f"pp{uid}_")
    return config
