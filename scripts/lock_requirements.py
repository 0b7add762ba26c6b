"""Write requirements.txt: every distribution pip installed in this venv, pinned.

`pip freeze` also lists the egg-info metadata that the ROS wheels carry inside them
(action_msgs, rclpy, …); those are not installable from the registry, so only
distributions with a dist-info directory whose INSTALLER is pip are kept.
"""

import importlib.metadata
import sys
from pathlib import Path

OWN = {"cell-mapping-control", "cell_mapping_control", "pip"}

lines = []
for dist in importlib.metadata.distributions():
    name = dist.metadata["Name"]
    path = getattr(dist, "_path", None)
    if name is None or name.lower() in OWN or path is None:
        continue
    installer = path / "INSTALLER"
    if path.suffix != ".dist-info" or not installer.exists() \
            or installer.read_text().strip() != "pip":
        continue   # metadata shipped inside another wheel (the ROS packages' egg-info)
    direct_url = path / "direct_url.json"
    if direct_url.exists() and "editable" in direct_url.read_text():
        continue   # this package, installed for development
    lines.append(f"{name}=={dist.version}")
header = ("# Pinned environment of cell_mapping_control (Python 3.12; regenerate with "
          "'make lock').\n")
Path(sys.argv[1]).write_text(header + "\n".join(sorted(set(lines), key=str.lower)) + "\n")
