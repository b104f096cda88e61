"""Which spherical cameras are attached: USB ids through pyusb, matched to /dev/video* through sysfs.

Works, and says why, when there is no camera, no /dev/video* or no libusb.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from pathlib import Path

KNOWN = {
    (0x05CA, 0x2711): "Ricoh Theta S (live streaming)",
    (0x05CA, 0x2712): "Ricoh Theta V",
    (0x05CA, 0x2715): "Ricoh Theta Z1",
    (0x05CA, 0x2717): "Ricoh Theta X",
}
VENDORS = {0x05CA: "Ricoh", 0x04E8: "Samsung"}


@dataclass
class Camera:
    vendor_id: int
    product_id: int
    name: str
    bus: str = ""
    video_devices: list[str] = field(default_factory=list)
    profile: str | None = None

    @property
    def usb_id(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"


def usb_devices() -> tuple[list[tuple[int, int, str]], str | None]:
    """(vendor, product, 'bus-port') of USB devices seen by pyusb, and a note when pyusb cannot look."""
    try:
        import usb.core
    except ImportError as exc:
        return [], f"pyusb is not installed ({exc})"
    try:
        devices = list(usb.core.find(find_all=True))
    except usb.core.NoBackendError:
        return [], "libusb is not available (install libusb-1.0-0): USB devices were not enumerated"
    except Exception as exc:  # permissions, a broken backend
        return [], f"USB enumeration failed: {exc}"
    out = []
    for d in devices:
        ports = ".".join(str(p) for p in (getattr(d, "port_numbers", None) or []))
        out.append((int(d.idVendor), int(d.idProduct), f"{d.bus}-{ports}" if ports else str(d.bus)))
    return out, None


def video_devices_by_usb_id(sysfs: Path = Path("/sys/class/video4linux")) -> dict[str, list[str]]:
    """{'vvvv:pppp': ['/dev/video0', ...]} from sysfs: each video node's USB parent holds idVendor/idProduct."""
    out: dict[str, list[str]] = {}
    if not sysfs.is_dir():
        return out
    for node in sorted(sysfs.iterdir()):
        try:
            parent = (node / "device").resolve()
        except OSError:
            continue
        for p in [parent, *parent.parents]:
            vid, pid = p / "idVendor", p / "idProduct"
            if vid.is_file() and pid.is_file():
                key = f"{vid.read_text().strip().lower()}:{pid.read_text().strip().lower()}"
                out.setdefault(key, []).append(f"/dev/{node.name}")
                break
    return out


def profile_for(usb_id: str, profiles) -> str | None:
    for prof in profiles:
        if any(fnmatch.fnmatch(usb_id, pattern) for pattern in prof.usb_ids):
            return prof.name
    return None


def find_cameras(usb_list=None, sysfs: Path = Path("/sys/class/video4linux"), profiles=None) -> tuple[list[Camera], list[str]]:
    """The spherical cameras attached, and notes on what could not be looked at."""
    from .profiles import list_profiles

    notes = []
    if usb_list is None:
        usb_list, note = usb_devices()
        if note:
            notes.append(note)
    profiles = list_profiles() if profiles is None else profiles
    nodes = video_devices_by_usb_id(sysfs)
    if not sysfs.is_dir() or not any(sysfs.iterdir()):
        notes.append(f"no video devices ({sysfs} is empty or absent)")
    cams = []
    seen = set()
    for vid, pid, bus in usb_list:
        if vid not in VENDORS:
            continue
        key = f"{vid:04x}:{pid:04x}"
        seen.add(key)
        name = KNOWN.get((vid, pid), f"{VENDORS[vid]} device {key}")
        cams.append(Camera(vid, pid, name, bus, nodes.get(key, []), profile_for(key, profiles)))
    for key, devs in nodes.items():  # a camera sysfs knows but libusb could not list
        vid, pid = (int(v, 16) for v in key.split(":"))
        if key not in seen and vid in VENDORS:
            cams.append(Camera(vid, pid, KNOWN.get((vid, pid), f"{VENDORS[vid]} device {key}"), "", devs, profile_for(key, profiles)))
    return cams, notes


def format_cameras(cams: list[Camera], notes: list[str]) -> str:
    lines = []
    if not cams:
        lines.append("no spherical camera found")
    for c in cams:
        devs = ", ".join(c.video_devices) or "no /dev/video* (not in streaming mode, or needs a loopback)"
        lines.append(f"{c.name} [{c.usb_id}] bus {c.bus or '?'}: {devs}; profile {c.profile or 'none (use --profile)'}")
    lines += [f"note: {n}" for n in notes]
    return "\n".join(lines)
