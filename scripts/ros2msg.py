"""Full ros2msg schema texts (rosbag2's layout) from the .msg files in schemas/ros2,
written independently of rigidflow's Rust code so the cross-checks test it."""
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "schemas" / "ros2"
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
              "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}


def _text(name):
    pkg, typ = name.split("/")
    return (ROOT / pkg / "msg" / f"{typ}.msg").read_text()


def _deps(name):
    pkg = name.split("/")[0]
    out = []
    for line in _text(name).splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        typ = line.split()[0].split("[")[0]
        if typ in PRIMITIVES:
            continue
        full = "std_msgs/Header" if typ == "Header" else (typ if "/" in typ else f"{pkg}/{typ}")
        if full not in out:
            out.append(full)
    return out


def definition(schema_name):
    """schema_name like 'sensor_msgs/msg/Image'."""
    short = schema_name.replace("/msg/", "/")
    text = _text(short)
    seen, queue = [short], [short]
    while queue:
        for dep in _deps(queue.pop(0)):
            if dep not in seen:
                seen.append(dep)
                queue.append(dep)
                text += "\n" + "=" * 80 + "\nMSG: " + dep + "\n" + _text(dep)
    return text
