"""Generators of 3D bridge frame models: straight box-girder decks and arch bridges (x along the track,
y to the left, z up; SI units).

Every generator returns a ``frame3d.FrameModel`` (or its ``ModalModel`` with ``modal=n``) whose track
line is the deck spine from x = 0 to x = L at y = 0, z = 0 (the deck's shear centre); rail points are
then placed with ``rail_interpolation(x, offset_y, height_z, direction)``.

Material constants (public design-code values):

- concrete C50 (GB 50010-2010 Table 4.1.5 / TB 10092-2017): E = 34.5 GPa, Poisson 0.2 so
  G = E / 2.4 = 14.4 GPa, reinforced / prestressed density 2600 kg/m^3 (unit weight 25-26 kN/m^3);
- structural steel Q345 / S355 (GB 50017, EN 1993-1-1): E = 206 GPa (EN: 210), G = 79 GPa,
  7850 kg/m^3;
- parallel-wire hanger strands of 7 mm galvanized wires: E = 195 GPa (GB/T 18365; 190-200 GPa).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from railvbi.bridge.frame3d import FrameModel, ModalModel, Section, build_frame

CONCRETE_C50 = {"E": 34.5e9, "G": 34.5e9 / 2.4, "rho": 2600.0}
STEEL_Q345 = {"E": 206.0e9, "G": 79.0e9, "rho": 7850.0}
HANGER_WIRE = {"E": 195.0e9, "G": 75.0e9, "rho": 7850.0}


def box_section(
    material: dict,
    depth: float,
    width: float,
    t_web: float,
    t_flange: float,
    extra_mass: float = 0.0,
    mass_factor: float = 1.0,
) -> Section:
    """Closed rectangular box of outer ``depth`` (along local z') and ``width`` (along y') [m].

    A = d b - (d - 2 tf)(b - 2 tw); Iy = (b d^3 - b_i d_i^3)/12 (bending in the x'-z' plane),
    Iz = (d b^3 - d_i b_i^3)/12; Bredt's torsion constant J = 4 A_m^2 / (2 (b - tw)/tf + 2 (d - tf)/tw)
    with A_m = (b - tw)(d - tf); shear areas Asz = 2 tw (d - tf) (webs), Asy = 2 tf (b - tw) (flanges).
    Mass per length = mass_factor rho A + extra_mass [kg/m] (mass_factor for diaphragms, stiffeners,
    concrete infill etc.).
    """
    di, bi = depth - 2 * t_flange, width - 2 * t_web
    A = depth * width - di * bi
    Am = (width - t_web) * (depth - t_flange)
    J = 4 * Am**2 / (2 * (width - t_web) / t_flange + 2 * (depth - t_flange) / t_web)
    return Section(
        E=material["E"],
        G=material["G"],
        rho=material["rho"],
        A=A,
        Iy=(width * depth**3 - bi * di**3) / 12,
        Iz=(depth * width**3 - di * bi**3) / 12,
        J=J,
        mass_per_length=mass_factor * material["rho"] * A + extra_mass,
        Asy=2 * t_flange * (width - t_web),
        Asz=2 * t_web * (depth - t_flange),
    )


def rect_section(material: dict, depth: float, width: float) -> Section:
    """Solid rectangle of ``depth`` (along local z') and ``width`` (along y') [m].

    Iy = b d^3/12, Iz = d b^3/12, J = beta d b^3 (Saint-Venant, beta = 1/3 - 0.21 (s/l)(1 - (s/l)^4/12)
    with s, l the short and long sides), shear areas 5/6 A.
    """
    s, l = min(depth, width), max(depth, width)
    beta = 1 / 3 - 0.21 * (s / l) * (1 - (s / l) ** 4 / 12)
    A = depth * width
    return Section(
        E=material["E"],
        G=material["G"],
        rho=material["rho"],
        A=A,
        Iy=width * depth**3 / 12,
        Iz=depth * width**3 / 12,
        J=beta * l * s**3,
        Asy=5 / 6 * A,
        Asz=5 / 6 * A,
    )


def round_bar_section(material: dict, area: float, mass_per_length: float | None = None) -> Section:
    """Solid round bar or compact strand of cross-section ``area`` [m^2]: I = A^2/(4 pi), J = 2 I."""
    I = area**2 / (4 * np.pi)
    return Section(
        E=material["E"],
        G=material["G"],
        rho=material["rho"],
        A=area,
        Iy=I,
        Iz=I,
        J=2 * I,
        mass_per_length=mass_per_length,
    )


def hsr_box_girder() -> Section:
    """Single-cell prestressed concrete box deck of a double-track high-speed line (C50).

    Modelled on the Chinese standard 32 m box girder (top width 12 m, bottom 5.5-5.7 m, depth 3.05 m,
    A of about 8.9 m^2, vertical I of about 11-12 m^4) deepened to 4.0 m, as for the tie girders of
    100-200 m arch and continuous beam-arch bridges:

    - A = 10.5 m^2 (thicker bottom slab and webs than the 32 m girder);
    - Iy = 22 m^4 (vertical bending: 11.5 m^4 x (4.0 / 3.05)^2 = 19.8 m^4, plus the bottom slab);
    - Iz = 110 m^4 (lateral bending of a 12 m wide section, top slab dominant);
    - J = 35 m^4 (Bredt: A_m of about 6.5 m x 3.7 m, sum s/t of about 55 gives 4 A_m^2 / sum = 42;
      taken lower for the open cantilever slabs and the distortion of a single cell);
    - mass 10.5 x 2600 = 27 300 kg/m plus 12 000 kg/m second-stage dead load (ballastless double
      track, rails, cable troughs, barriers and parapets, about 120 kN/m): 39 300 kg/m;
    - Ip = Iy + Iz: torsional inertia (m/A)(Iy + Iz) = 4.9e5 kg m (radius of gyration 3.55 m, about
      that of a 12 m wide deck);
    - Euler-Bernoulli (shear deformation of a 4 m deep box over 5-10 m elements only matters for its
      local modes; the rail interpolation is then exactly Hermite).
    """
    return Section(
        E=CONCRETE_C50["E"],
        G=CONCRETE_C50["G"],
        rho=CONCRETE_C50["rho"],
        A=10.5,
        Iy=22.0,
        Iz=110.0,
        J=35.0,
        mass_per_length=10.5 * 2600.0 + 12000.0,
    )


def cross_arm_section() -> Section:
    """Transverse arm from the deck spine to a hanger or column anchorage (cross girder / diaphragm).

    Concrete, stiff against vertical bending and twist (a 3.5 m deep diaphragm over its arm): A = 8 m^2,
    Iy = 8 m^4, Iz = 8 m^4, J = 10 m^4. Its mass is already in the deck's mass per length, so it
    carries only a nominal 500 kg/m to keep the mass matrix definite at the anchorage nodes.
    """
    return Section(
        E=CONCRETE_C50["E"],
        G=CONCRETE_C50["G"],
        rho=CONCRETE_C50["rho"],
        A=8.0,
        Iy=8.0,
        Iz=8.0,
        J=10.0,
        mass_per_length=500.0,
    )


def box_girder(
    spans,
    section: Section,
    elements_per_span: int,
    damping_ratio: float = 0.0,
    modal: int | None = None,
    rail_height: float = 0.0,
    *,
    rotary_inertia: bool | None = None,
    torsional_mass: str | None = None,
) -> FrameModel | ModalModel:
    """A straight deck along x over ``spans`` [m], on supports at every span end.

    Supports: v, w and theta_x held at every support (torsion held by the bearing pairs); u held at
    x = 0 only. The track line is the whole spine; ``rail_height`` [m] is the rail heads' height
    above it (for lateral contacts). ``elements_per_span`` equal elements per span.
    ``rotary_inertia``, ``torsional_mass``: set on the section if given (``with_mass_options``).
    """
    spans = [float(s) for s in spans]
    x = [0.0]
    support_nodes = [0]
    for L in spans:
        x.extend(x[-1] + L * np.arange(1, elements_per_span + 1) / elements_per_span)
        support_nodes.append(len(x) - 1)
    n = len(x)
    nodes = np.c_[np.asarray(x), np.zeros(n), np.zeros(n)]
    elements = np.c_[np.arange(n - 1), np.arange(1, n)]
    supports: dict[int, tuple[str, ...]] = {i: ("v", "w", "rx") for i in support_nodes}
    supports[0] = ("u", "v", "w", "rx")
    return build_frame(
        nodes,
        elements,
        with_mass_options(section, rotary_inertia, torsional_mass),
        supports,
        damping_ratio=damping_ratio,
        modal=modal,
        track=np.arange(n),
        rail_height=rail_height,
    )


def with_mass_options(
    section: Section, rotary_inertia: bool | None = None, torsional_mass: str | None = None
) -> Section:
    """``section`` with ``rotary_inertia`` and ``torsional_mass`` set where given (None: as it is).
    ``torsional_mass = "J"`` and ``rotary_inertia`` on the sections with shear areas are the
    conventions of OpenSees's elasticBeamColumn / ElasticTimoshenkoBeam with -cMass."""
    kw: dict = {}
    if rotary_inertia is not None:
        kw["rotary_inertia"] = bool(rotary_inertia)
    if torsional_mass is not None:
        kw["torsional_mass"] = torsional_mass
    return dataclasses.replace(section, **kw) if kw else section


class _Mesh:
    """Nodes, elements and section indices collected while a generator lays out a bridge."""

    def __init__(self):
        self.nodes: list[tuple[float, float, float]] = []
        self.elements: list[tuple[int, int]] = []
        self.sec: list[int] = []

    def node(self, x: float, y: float, z: float) -> int:
        self.nodes.append((float(x), float(y), float(z)))
        return len(self.nodes) - 1

    def line(self, a: int, b: int, sec: int, n_el: int) -> list[int]:
        """Join nodes a and b by ``n_el`` equal elements; returns the node chain a .. b."""
        pa, pb = np.array(self.nodes[a]), np.array(self.nodes[b])
        chain = [a] + [self.node(*(pa + (pb - pa) * k / n_el)) for k in range(1, n_el)] + [b]
        for i, j in zip(chain[:-1], chain[1:], strict=True):
            self.element(i, j, sec)
        return chain

    def element(self, a: int, b: int, sec: int) -> None:
        self.elements.append((a, b))
        self.sec.append(sec)


def arch_bridge(
    span: float = 150.0,
    rise: float = 30.0,
    deck_section: Section | None = None,
    rib_section: Section | None = None,
    hanger_or_column_section: Section | None = None,
    n_panels: int | None = None,
    kind: str = "tied",
    *,
    n_ribs: int = 2,
    rib_half_spacing: float | None = None,
    deck_elements_per_panel: int | None = None,
    rib_elements_per_panel: int | None = None,
    column_element_length: float = 5.0,
    brace_section: Section | None = None,
    clearance: float = 9.0,
    crown_gap: float = 3.5,
    rail_height: float = 2.5,
    damping_ratio: float = 0.0,
    modal: int | None = None,
    rotary_inertia: bool | None = None,
    torsional_mass: str | None = None,
) -> FrameModel | ModalModel:
    """A single-span arch bridge of ``span`` [m] with a box-girder deck from x = 0 to L at z = 0.

    Layout
    ------
    Parabolic rib(s) z(x) = z_s + rise 4 (x/L)(1 - x/L), at y = +-b (``n_ribs`` = 2) or y = 0 (one
    central rib). At each of the ``n_panels - 1`` inner panel points a vertical hanger (tied arch)
    or column (deck arch) joins the rib to the deck; with two ribs it ends at an anchorage node
    (x, +-b, 0) tied to the spine by a stiff transverse arm (``cross_arm_section``).

    - ``kind="tied"``: ribs above the deck springing from its ends (z_s = 0): the deck is the tie.
      Hangers are single elements (linear analysis has no cable tension stiffening: subdividing them
      would only add spurious slack-cable modes). Two ribs are braced where they are more than
      ``clearance`` [m] above the deck by transverse struts at every panel point and alternating
      diagonals between them. Deck supports at x = 0 (u, v, w, theta_x held) and x = L (v, w,
      theta_x): end cross girders on bearing pairs.
    - ``kind="deck"``: ribs below the deck, crown ``crown_gap`` [m] below the spine (girder depth),
      springings fixed at x = 0 and L at z_s = -(rise + crown_gap); columns subdivided into elements
      of at most ``column_element_length`` [m]; two ribs joined by a transverse strut at every column.
      Deck ends on abutments as for the tied arch.

    Default properties (see ``generators`` module docstring for the materials)
    -----------------------------------------------------------------------
    Deck: ``hsr_box_girder`` (C50 PC box, A = 10.5 m^2, Iy = 22 m^4, Iz = 110 m^4, J = 35 m^4,
    39.3 t/m with second-stage dead load).

    Tied arch (after steel / concrete-filled-tube ribs of 100-180 m railway tied arches, span/rise
    about 1/5, rib depth about L/60-L/50):

    - ribs: Q345 steel box 3.5 m deep x 2.2 m wide, 50 mm webs and flanges (``box_section``:
      A = 0.56 m^2, Iy = 0.98 m^4 in plane, Iz = 0.48 m^4, J = 0.98 m^4), mass x 1.25 for
      diaphragms and stiffeners: 5 500 kg/m per rib;
    - hangers: 151 wires of 7 mm (A = 5.81e-3 m^2, E = 195 GPa), 55 kg/m with sheathing and sockets;
    - bracing: steel box 1.2 m x 1.2 m x 24 mm (A = 0.113 m^2, I = 0.026 m^4), mass x 1.2;
    - default 30 panels (5 m hanger spacing), b = 7.0 m (ribs outside a 12-14 m double-track deck).

    Deck arch (after reinforced-concrete box-rib railway arches of 150-200 m):

    - ribs: C50 box 3.5 m deep x 3.0 m wide, 0.45 m walls (A = 5.04 m^2, Iy = 7.6 m^4 in plane,
      Iz = 5.9 m^4, J = 9.7 m^4), mass x 1.1 for diaphragms: 14 400 kg/m per rib;
    - columns: C50 solid 1.6 m (along x) x 2.0 m (along y) (A = 3.2 m^2; local z' = global x);
    - struts: C50 solid 1.2 m x 1.5 m;
    - default 16 panels (9.4 m column spacing), b = 4.0 m (ribs under the box webs' bearings).

    With the defaults the full model has 421 nodes / 2519 free DOFs (tied) and 385 nodes / 2279 free
    DOFs (deck); the first vertical bending mode (antisymmetric) is at 1.12 Hz (tied) and 1.98 Hz
    (deck), checked to lie in 1-3 Hz by the tests.

    Parameters
    ----------
    span, rise : arch span and rise [m]
    deck_section, rib_section, hanger_or_column_section, brace_section : None = the defaults above
    n_panels : number of hanger / column panels along the span
    kind : "tied" (rib above the deck, hangers) or "deck" (rib below, columns)
    n_ribs : 2 (ribs at y = +-rib_half_spacing) or 1 (central rib at y = 0)
    deck_elements_per_panel, rib_elements_per_panel : mesh density (None: 4 tied, 6 deck)
    column_element_length : longest column element [m] (deck arch)
    clearance : height above the deck below which the tied-arch ribs are not braced [m]
    crown_gap : depth of the deck arch's crown below the spine [m]
    rail_height : rail heads above the spine [m]: about 1.8 m from the shear centre of the 4 m box
        to its top slab plus 0.7 m of ballastless track (slab, mortar, rail)
    damping_ratio : Rayleigh damping ratio on the first two modes [-]
    modal : reduce to this many modes (returns a ModalModel)
    rotary_inertia, torsional_mass : set on every section if given (``with_mass_options``)
    """
    if kind not in ("tied", "deck"):
        raise ValueError(f"kind must be 'tied' or 'deck', got {kind!r}")
    if n_ribs not in (1, 2):
        raise ValueError(f"n_ribs must be 1 or 2, got {n_ribs}")
    tied = kind == "tied"
    L = float(span)
    n_panels = int(n_panels if n_panels is not None else (30 if tied else 16))
    b = float(rib_half_spacing if rib_half_spacing is not None else (7.0 if tied else 4.0))
    deck_elements_per_panel = int(deck_elements_per_panel or (4 if tied else 6))
    rib_elements_per_panel = int(rib_elements_per_panel or (4 if tied else 6))
    deck = deck_section or hsr_box_girder()
    if tied:
        rib = rib_section or box_section(STEEL_Q345, 3.5, 2.2, 0.05, 0.05, mass_factor=1.25)
        link = hanger_or_column_section or round_bar_section(HANGER_WIRE, 151 * np.pi * 0.0035**2, 55.0)
        brace = brace_section or box_section(STEEL_Q345, 1.2, 1.2, 0.024, 0.024, mass_factor=1.2)
    else:
        rib = rib_section or box_section(CONCRETE_C50, 3.5, 3.0, 0.45, 0.45, mass_factor=1.1)
        link = hanger_or_column_section or rect_section(CONCRETE_C50, 1.6, 2.0)
        brace = brace_section or rect_section(CONCRETE_C50, 1.2, 1.5)
    sections = tuple(
        with_mass_options(sec, rotary_inertia, torsional_mass)
        for sec in (deck, rib, link, brace, cross_arm_section())
    )
    DECK, RIB, LINK, BRACE, ARM = range(5)

    mesh = _Mesh()
    n_deck = n_panels * deck_elements_per_panel
    x_deck = L * np.arange(n_deck + 1) / n_deck
    spine = [mesh.node(x, 0.0, 0.0) for x in x_deck]
    for i, j in zip(spine[:-1], spine[1:], strict=True):
        mesh.element(i, j, DECK)
    z_s = 0.0 if tied else -(rise + crown_gap)
    ys = (b, -b) if n_ribs == 2 else (0.0,)
    panel_x = L * np.arange(n_panels + 1) / n_panels
    panel_spine = [spine[k * deck_elements_per_panel] for k in range(n_panels + 1)]

    def anchorage(k: int, y: float) -> int:
        """Node at (x_k, y, 0) on the deck: the spine node itself, or the end of a transverse arm."""
        if y == 0.0:
            return panel_spine[k]
        a = mesh.node(panel_x[k], y, 0.0)
        mesh.element(panel_spine[k], a, ARM)
        return a

    n_rib = n_panels * rib_elements_per_panel
    x_rib = L * np.arange(n_rib + 1) / n_rib
    z_rib = z_s + rise * 4 * (x_rib / L) * (1 - x_rib / L)
    supports: dict[int, object] = {spine[0]: ("u", "v", "w", "rx"), spine[-1]: ("v", "w", "rx")}
    ribs = []
    for y in ys:
        if tied:  # springings on the deck ends (end cross girders): the deck is the tie
            inner = [mesh.node(x, y, z) for x, z in zip(x_rib[1:-1], z_rib[1:-1], strict=True)]
            chain = [anchorage(0, y), *inner, anchorage(n_panels, y)]
        else:
            chain = [mesh.node(x, y, z) for x, z in zip(x_rib, z_rib, strict=True)]
            supports[chain[0]] = "fixed"
            supports[chain[-1]] = "fixed"
        for i, j in zip(chain[:-1], chain[1:], strict=True):
            mesh.element(i, j, RIB)
        ribs.append(chain)
        for k in range(1, n_panels):
            r = chain[k * rib_elements_per_panel]
            a = anchorage(k, y)
            if tied:
                mesh.element(r, a, LINK)
            else:
                height = -z_rib[k * rib_elements_per_panel]
                mesh.line(r, a, LINK, max(1, int(np.ceil(height / column_element_length - 1e-9))))
    if n_ribs == 2:
        left, right = ribs
        braced = [
            k for k in range(1, n_panels) if (not tied) or z_rib[k * rib_elements_per_panel] > clearance
        ]
        for k in braced:
            mesh.element(left[k * rib_elements_per_panel], right[k * rib_elements_per_panel], BRACE)
        if tied:
            for i, (k0, k1) in enumerate(zip(braced[:-1], braced[1:], strict=True)):
                one, other = (left, right) if i % 2 == 0 else (right, left)
                mesh.element(one[k0 * rib_elements_per_panel], other[k1 * rib_elements_per_panel], BRACE)

    return build_frame(
        np.asarray(mesh.nodes),
        np.asarray(mesh.elements),
        sections,
        supports,
        damping_ratio=damping_ratio,
        modal=modal,
        section_index=np.asarray(mesh.sec),
        track=np.asarray(spine),
        rail_height=rail_height,
    )
