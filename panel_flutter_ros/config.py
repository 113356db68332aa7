"""Panel configuration: YAML files in ``config/panels`` loaded into validated dataclasses.

Every value is SI. Errors name the offending field with its full path
(``mesh.nx``, ``material.E``) so a user can fix the file without reading code.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

EDGE_CONDITIONS = ("clamped", "simply_supported", "free")
#: plate elements a panel file may name (implemented in panel_flutter_ros.model; a test keeps the two in step)
ELEMENT_NAMES = ("bfs", "triangle", "triangle_bciz")
_EDGE_ALIASES = {"ss": "simply_supported", "simply-supported": "simply_supported", "c": "clamped"}

# Largest mesh (cells = nx * ny) a panel may have. The model keeps dense (n_dof x n_dof)
# matrices: 3000 BFS cells are ~12 000 DOFs, ~1.2 GB per dense matrix and several of them
# per analysis; the documented convergence studies use up to 2688 cells (48x56).
MAX_MESH_CELLS = 3000
MAX_PANEL_FILE_BYTES = 1 << 20  # a panel file is a few hundred bytes; refuse to parse anything huge

# Physically plausible ranges of the SI inputs (lo, hi, unit). A value outside is a typo or a
# unit mistake (mm for m, psi for Pa); far outside, the matrices overflow (E = 1e300 makes
# omega^4 infinite) or vanish (E = 1e-300 gives D = 0).
PHYSICAL_RANGES: dict[str, tuple[float, float, str]] = {
    "length": (1e-4, 1e3, "m"),  # panel dimensions: 0.1 mm .. 1 km
    "thickness": (1e-7, 10.0, "m"),  # and at most MAX_THICKNESS_RATIO of the smallest side
    "modulus": (1e3, 1e13, "Pa"),  # soft elastomers .. ten times diamond (1.2e12 Pa)
    "density": (1.0, 1e5, "kg/m^3"),  # foams .. four times osmium (22 590 kg/m^3)
    "speed_of_sound": (1.0, 1e5, "m/s"),
    "air_density": (1e-9, 1e4, "kg/m^3"),  # near vacuum .. liquids
    "dynamic_pressure": (0.0, 1e9, ""),  # lambda [-] (piston) or lambda_1 [N/m] (subsonic)
    "voltage": (1e-3, 1e5, "V"),
    "d31": (-1e-6, 1e-6, "m/V"),  # PZT: -1.7e-10
    "patch_thickness": (1e-7, 0.1, "m"),
}
# Kirchhoff (thin-plate) theory: thickness well below the in-plane size. Beyond 1/5 of the
# smallest side transverse shear changes the lowest frequencies by several per cent.
MAX_THICKNESS_RATIO = 0.2
PISTON_MACH_RANGE = (math.sqrt(2.0), 5.0)  # first-order piston theory: sqrt(2) < M < 5 (open)
# The low-speed subsonic formula is incompressible and quasi-steady: above M = 0.3 the
# Prandtl-Glauert factor 1/sqrt(1 - M^2) alone exceeds 1.05, and it is meaningless at M >= 1.
SUBSONIC_MACH_MAX = 0.3


class ConfigError(ValueError):
    """A panel or parameter file that cannot be used; the message (one line) names the file and field."""


@dataclass(frozen=True)
class Material:
    E: float  # Young's modulus [Pa]
    nu: float  # Poisson ratio [-]
    rho: float  # density [kg/m^3]


@dataclass(frozen=True)
class Geometry:
    """Planform. ``rectangle``: length_x (streamwise, ``a``) x width_y.

    ``parallelogram``: streamwise ``chord``, ``span`` normal to the root (y direction),
    leading and trailing edges swept back by ``sweep_deg``; root edge on y = 0.
    """

    shape: str
    length_x: float = 0.0
    width_y: float = 0.0
    chord: float = 0.0
    span: float = 0.0
    sweep_deg: float = 0.0

    @property
    def reference_length(self) -> float:
        """Panel length along the flow [m] (``a`` in lambda = 2 q a^3 / (beta D))."""
        return self.length_x if self.shape == "rectangle" else self.chord


@dataclass(frozen=True)
class MeshSpec:
    element: str  # registered element name (``bfs``, ``triangle``...)
    nx: int  # cells along x (chordwise)
    ny: int  # cells along y (spanwise)
    diagonal: str = "right"  # triangle split direction


@dataclass(frozen=True)
class AeroSpec:
    theory: str  # ``piston`` | ``subsonic`` | ``none``
    mach: float = 2.0
    speed_of_sound: float = 295.07  # [m/s]
    air_density: float = 1.225  # [kg/m^3], used by the subsonic theory
    dynamic_pressure: float = 0.0  # theory parameter (lambda or lambda_1) of the default condition
    # False drops the theory's aerodynamic damping matrix (e.g. piston theory without its w_t term,
    # as the reference paper's undamped model); the stiffness and added mass stay.
    aerodynamic_damping: bool = True


@dataclass(frozen=True)
class PiezoSpec:
    E: float = 63.0e9
    rho: float = 7600.0
    nu: float = 0.35
    d31: float = -166e-12  # [m/V]
    thickness: float = 0.25e-3  # t_p [m]
    v_max: float = 200.0  # [V]
    actuators: Any = "all"  # ``all`` | ``end`` | ``interior`` | list of element numbers (1-based)


@dataclass(frozen=True)
class PanelConfig:
    name: str
    geometry: Geometry
    thickness: float  # h [m]
    material: Material
    mesh: MeshSpec
    boundary: dict[str, str]
    aero: AeroSpec
    structural_damping: float = 0.0  # modal damping ratio zeta_s on in-vacuo modes
    piezo: PiezoSpec = field(default_factory=PiezoSpec)
    source: str = "<memory>"

    @property
    def bending_rigidity(self) -> float:
        """D = E h^3 / (12 (1 - nu^2)) [N m]."""
        m = self.material
        return m.E * self.thickness**3 / (12.0 * (1.0 - m.nu**2))

    @property
    def mass_per_area(self) -> float:
        """rho h [kg/m^2]."""
        return self.material.rho * self.thickness

    def with_mesh(self, nx: int, ny: int) -> PanelConfig:
        """Same panel on another mesh (at most MAX_MESH_CELLS cells; raises ConfigError)."""
        nx, ny = _mesh_size(nx, ny, "mesh")
        return _replace(self, mesh=MeshSpec(self.mesh.element, nx, ny, self.mesh.diagonal))

    def with_damping(self, zeta: float) -> PanelConfig:
        return _replace(self, structural_damping=_number({"z": zeta}, "z", "structural_damping", lo=0.0))

    def with_aerodynamic_damping(self, enabled: bool) -> PanelConfig:
        """Same panel with the aerodynamic damping term switched on or off (``aero.aerodynamic_damping``)."""
        return _replace(self, aero=_replace(self.aero, aerodynamic_damping=bool(enabled)))


def _replace(cfg: Any, **changes: Any) -> Any:
    from dataclasses import replace

    return replace(cfg, **changes)


# ---------------------------------------------------------------------------- parsing helpers


def _section(d: dict, key: str, path: str, required: bool = True) -> dict:
    if key not in d:
        if required:
            raise ConfigError(f"missing required section '{path}'")
        return {}
    v = d[key]
    if not isinstance(v, dict):
        raise ConfigError(f"'{path}' must be a mapping, got {type(v).__name__}")
    return v


def _show(v: Any, limit: int = 60) -> str:
    """repr of a value, shortened so that an error stays one readable line."""
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(d: dict, key: str, path: str, *, default: float | None = None, lo: float | None = None,
            lo_open: bool = False, hi: float | None = None, physical: str | None = None) -> float:
    """A finite float field; ``physical`` names a :data:`PHYSICAL_RANGES` entry it must lie in."""
    if key not in d or d[key] is None:
        if default is None:
            raise ConfigError(f"missing required field '{path}'")
        return float(default)
    v = d[key]
    if isinstance(v, bool):  # YAML true/false: float(True) would silently be 1.0
        raise ConfigError(f"'{path}' must be a number, got the boolean {v!r}")
    if not isinstance(v, (int, float)):
        try:
            v = float(v) if isinstance(v, str) else None  # YAML reads 68.95e9 without a dot as a string
        except ValueError:
            v = None
        if v is None:
            raise ConfigError(f"'{path}' must be a number, got {_show(d[key])}")
    try:
        v = float(v)
    except OverflowError:  # an integer beyond the float range
        raise ConfigError(f"'{path}' must be finite, got an integer of {len(str(d[key]))} digits") from None
    if not math.isfinite(v):
        raise ConfigError(f"'{path}' must be finite, got {v}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(f"'{path}' must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ConfigError(f"'{path}' must be <= {hi:g}, got {v:g}")
    if physical is not None:
        p_lo, p_hi, unit = PHYSICAL_RANGES[physical]
        if not p_lo <= v <= p_hi:
            u = f" {unit}" if unit else ""
            raise ConfigError(f"'{path}' = {v:g}{u} is outside the physically plausible range "
                              f"[{p_lo:g}, {p_hi:g}]{u} (PHYSICAL_RANGES['{physical}']; check the unit)")
    return v


def _boolean(d: dict, key: str, path: str, *, default: bool) -> bool:
    v = d.get(key, default)
    if not isinstance(v, bool):
        raise ConfigError(f"'{path}' must be true or false, got {v!r}")
    return v


def _positive_int(v: Any, path: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or int(v) != v or v < 1:
        raise ConfigError(f"'{path}' must be a positive integer, got {_show(v)}")
    return int(v)


def _mesh_size(nx: Any, ny: Any, path: str) -> tuple[int, int]:
    """Validated cell counts ``(nx, ny)`` of mesh ``path``, at most MAX_MESH_CELLS cells in all."""
    nx, ny = _positive_int(nx, f"{path}.nx"), _positive_int(ny, f"{path}.ny")
    for n, axis in ((nx, "x"), (ny, "y")):
        if n > MAX_MESH_CELLS:  # checked alone first: the product of two huge counts is unreadable
            raise ConfigError(f"'{path}' asks for {n:.6g} cells along {axis}, more than MAX_MESH_CELLS = "
                              f"{MAX_MESH_CELLS} in all")
    if nx * ny > MAX_MESH_CELLS:
        raise ConfigError(f"'{path}' {nx}x{ny} has {nx * ny} cells, more than MAX_MESH_CELLS = {MAX_MESH_CELLS} "
                          "(the model's dense matrices would not fit in memory)")
    return nx, ny


_MESH_TEXT = re.compile(r"\s*(\d{1,9})\s*[xX]\s*(\d{1,9})\s*")


def parse_mesh(text: Any, field: str = "mesh") -> tuple[int, int] | None:
    """The one mesh-override parser: ``'6x8'`` -> (6, 8); ``''``/None -> None (keep the file's mesh).

    ``field`` names the option or parameter in the message (``--mesh``, ``mesh``). Raises
    ConfigError for anything else, for counts < 1 and for more than MAX_MESH_CELLS cells.
    """
    if text is None:
        return None
    if not isinstance(text, str):
        raise ConfigError(f"'{field}' must be a string 'NXxNY' such as '8x8', got {_show(text)}")
    if not text.strip():
        return None
    m = _MESH_TEXT.fullmatch(text)
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise ConfigError(f"'{field}' must look like NXxNY (positive integers, e.g. 8x8), got {_show(text)}")
    return _mesh_size(int(m.group(1)), int(m.group(2)), field)


def _parse(raw: Any, source: str) -> PanelConfig:
    """Validated PanelConfig; every error names ``source`` and the field, on one line."""
    try:
        return _parse_fields(raw, source)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _choice(d: dict, key: str, path: str, choices: tuple[str, ...], default: str) -> str:
    v = d.get(key, default)
    if not isinstance(v, str) or v not in choices:
        raise ConfigError(f"'{path}' must be {' or '.join(choices)}, got {_show(v)}")
    return v


def _parse_fields(raw: Any, source: str) -> PanelConfig:
    if not isinstance(raw, dict):
        raise ConfigError(f"a panel file must be a YAML mapping, got {type(raw).__name__}")
    name = raw.get("name", Path(source).stem)
    if isinstance(name, bool) or not isinstance(name, (str, int, float)):
        raise ConfigError(f"'name' must be a string, got {_show(name)}")
    name = str(name)

    g = _section(raw, "geometry", "geometry")
    shape = _choice(g, "shape", "geometry.shape", ("rectangle", "parallelogram"), "rectangle")
    if shape == "rectangle":
        geometry = Geometry("rectangle",
                            length_x=_number(g, "length_x", "geometry.length_x", lo=0, lo_open=True, physical="length"),
                            width_y=_number(g, "width_y", "geometry.width_y", lo=0, lo_open=True, physical="length"))
        sides = (geometry.length_x, geometry.width_y)
    else:
        geometry = Geometry("parallelogram",
                            chord=_number(g, "chord", "geometry.chord", lo=0, lo_open=True, physical="length"),
                            span=_number(g, "span", "geometry.span", lo=0, lo_open=True, physical="length"),
                            sweep_deg=_number(g, "sweep_deg", "geometry.sweep_deg", default=0.0,
                                              lo=-75.0, hi=75.0))
        sides = (geometry.chord, geometry.span)

    thickness = _number(raw, "thickness", "thickness", lo=0, lo_open=True, physical="thickness")
    if thickness > MAX_THICKNESS_RATIO * min(sides):
        raise ConfigError(f"'thickness' = {thickness:g} m is not thin: Kirchhoff plate theory needs at most "
                          f"MAX_THICKNESS_RATIO = {MAX_THICKNESS_RATIO:g} of the smallest side ({min(sides):g} m)")
    m = _section(raw, "material", "material")
    material = Material(E=_number(m, "E", "material.E", lo=0, lo_open=True, physical="modulus"),
                        nu=_number(m, "nu", "material.nu", lo=-0.99, hi=0.4999),
                        rho=_number(m, "rho", "material.rho", lo=0, lo_open=True, physical="density"))

    ms = _section(raw, "mesh", "mesh")
    element = ms.get("element")
    if element is None:
        raise ConfigError("missing required field 'mesh.element'")
    if not isinstance(element, str) or element not in ELEMENT_NAMES:
        raise ConfigError(f"'mesh.element' is {_show(element)}; known elements: {', '.join(ELEMENT_NAMES)}")
    if "nx" not in ms or "ny" not in ms:
        raise ConfigError(f"missing required field 'mesh.{'nx' if 'nx' not in ms else 'ny'}'")
    diagonal = _choice(ms, "diagonal", "mesh.diagonal", ("right", "left", "alternate"), "right")
    mesh = MeshSpec(element, *_mesh_size(ms["nx"], ms["ny"], "mesh"), diagonal)

    b = _section(raw, "boundary", "boundary")
    edges = ("x0", "xa", "y0", "yb") if shape == "rectangle" else ("root", "tip", "leading", "trailing")
    boundary = {}
    for k, v in b.items():
        if k not in edges:
            raise ConfigError(f"'boundary.{k}': unknown edge for a {shape}; edges are {', '.join(edges)}")
        cond = _EDGE_ALIASES.get(v, v) if isinstance(v, str) else v
        if cond not in EDGE_CONDITIONS:
            raise ConfigError(f"'boundary.{k}' must be one of {', '.join(EDGE_CONDITIONS)}, got {_show(v)}")
        boundary[k] = cond
    for k in edges:
        boundary.setdefault(k, "free")

    a = _section(raw, "aero", "aero", required=False)
    theory = _choice(a, "theory", "aero.theory", ("piston", "subsonic", "none"),
                     "piston" if shape == "rectangle" else "subsonic")
    mach = _number(a, "mach", "aero.mach", default=2.0 if theory == "piston" else 0.05, lo=0, lo_open=True)
    check_mach(theory, mach, "aero.mach")
    aero = AeroSpec(theory=theory, mach=mach,
                    speed_of_sound=_number(a, "speed_of_sound", "aero.speed_of_sound", default=295.07,
                                           lo=0, lo_open=True, physical="speed_of_sound"),
                    air_density=_number(a, "air_density", "aero.air_density", default=1.225, lo=0, lo_open=True,
                                        physical="air_density"),
                    dynamic_pressure=_number(a, "dynamic_pressure", "aero.dynamic_pressure", default=0.0, lo=0,
                                             physical="dynamic_pressure"),
                    aerodynamic_damping=_boolean(a, "aerodynamic_damping", "aero.aerodynamic_damping", default=True))

    zeta = _number(_section(raw, "damping", "damping", required=False), "structural_zeta",
                   "damping.structural_zeta", default=0.0, lo=0.0, hi=1.0)

    p = _section(raw, "piezo", "piezo", required=False)
    actuators = _actuators(p.get("actuators", "all"))
    piezo = PiezoSpec(E=_number(p, "E", "piezo.E", default=63.0e9, lo=0, lo_open=True, physical="modulus"),
                      rho=_number(p, "rho", "piezo.rho", default=7600.0, lo=0, lo_open=True, physical="density"),
                      nu=_number(p, "nu", "piezo.nu", default=0.35, lo=-0.99, hi=0.4999),
                      d31=_number(p, "d31", "piezo.d31", default=-166e-12, physical="d31"),
                      thickness=_number(p, "thickness", "piezo.thickness", default=0.25e-3, lo=0, lo_open=True,
                                        physical="patch_thickness"),
                      v_max=_number(p, "v_max", "piezo.v_max", default=200.0, lo=0, lo_open=True, physical="voltage"),
                      actuators=actuators)
    return PanelConfig(name=name, geometry=geometry, thickness=thickness, material=material, mesh=mesh,
                       boundary=boundary, aero=aero, structural_damping=zeta, piezo=piezo, source=source)


def check_mach(theory: str, mach: float, path: str = "aero.mach") -> float:
    """``mach`` if the aerodynamic ``theory`` is valid there, else ConfigError naming ``path``.

    Piston theory: ``sqrt(2) < M < 5`` (PISTON_MACH_RANGE); the low-speed subsonic formula:
    ``0 < M <= SUBSONIC_MACH_MAX``. The theories check the same ranges when they are built.
    """
    if not (isinstance(mach, (int, float)) and math.isfinite(mach) and mach > 0):
        raise ConfigError(f"'{path}' must be a finite number > 0, got {_show(mach)}")
    lo, hi = PISTON_MACH_RANGE
    if theory == "piston" and not lo < mach < hi:
        raise ConfigError(f"'{path}' = {mach:g}: first-order piston theory needs sqrt(2) < M < {hi:g}")
    if theory == "subsonic" and mach > SUBSONIC_MACH_MAX:
        raise ConfigError(f"'{path}' = {mach:g}: the low-speed (incompressible, quasi-steady) subsonic theory "
                          f"needs M <= SUBSONIC_MACH_MAX = {SUBSONIC_MACH_MAX:g}")
    return float(mach)


def _actuators(v: Any) -> str | list[int]:
    """``piezo.actuators``: a layout name or a non-empty list of distinct element numbers >= 1."""
    if isinstance(v, str) and v in ("all", "end", "interior"):
        return v
    if isinstance(v, list) and v and all(isinstance(e, int) and not isinstance(e, bool) and e >= 1 for e in v):
        if len(set(v)) != len(v):
            raise ConfigError(f"'piezo.actuators' lists an element twice: {_show(v)}")
        return v
    raise ConfigError(f"'piezo.actuators' must be all, end, interior or a list of element numbers (>= 1), "
                      f"got {_show(v)}")


def panel_from_dict(raw: dict, source: str = "<dict>") -> PanelConfig:
    """Validate a parsed panel mapping (a deep copy is taken)."""
    return _parse(copy.deepcopy(raw), source)


def load_panel(path: str | Path) -> PanelConfig:
    """Load a panel YAML file. ``path`` may also name an embedded panel (``ss_square``).

    Every failure is a one-line ConfigError naming the file (and the field, line or byte).
    """
    p = Path(path)
    if not p.exists():
        embedded = resolve_embedded(str(path))
        if embedded is None:
            raise ConfigError(f"panel file not found: {path}")
        p = embedded
    return _parse(read_yaml(p, "panel file"), str(p))


def read_yaml(path: Path, what: str = "file", max_bytes: int = MAX_PANEL_FILE_BYTES) -> Any:
    """Parsed YAML of a small text file; ConfigError (one line, naming the file) otherwise."""
    try:
        if not path.is_file():
            raise ConfigError(f"{path}: not a regular file")
        if (size := path.stat().st_size) > max_bytes:
            raise ConfigError(f"{path}: {size} bytes is too large for a {what} (limit {max_bytes} bytes)")
        data = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text (UTF-8) {what}: byte 0x{data[exc.start]:02x} at offset "
                          f"{exc.start}") from None
    try:
        return yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "?"
        what_went_wrong = " ".join(f"{exc.context or ''} {exc.problem or ''}".split())
        raise ConfigError(f"{path}: not valid YAML: syntax error at {where}: {what_went_wrong}") from None
    except yaml.YAMLError as exc:  # e.g. a reader error on control characters
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(exc).split())}") from None


def resolve_embedded(name: str, folder: str = "panels") -> Path | None:
    """Path of a file shipped inside the package under ``data/<folder>`` (``ss_square`` or ``ss_square.yaml``)."""
    stem = Path(name).name
    if not stem.endswith(".yaml"):
        stem += ".yaml"
    ref = resources.files("panel_flutter_ros").joinpath("data", folder, stem)
    if ref.is_file():
        return Path(str(ref))
    return None


DEFAULT_PANEL = "ss_square"

