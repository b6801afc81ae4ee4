#!/usr/bin/env python3
"""Author the project's simplified ANYmal-D URDF from the reference description.

What it does (and why):
  * keeps the 12 revolute leg joints; the inspection payload's pan/tilt joints are
    treated as fixed (they are not actuated by the locomotion stack);
  * lumps every fixed sub-link into the moving link it hangs from: total mass,
    combined centre of mass, inertia combined with the parallel-axis theorem, so the
    rigid-body dynamics equal the reference model's;
  * replaces the collision set by 13 primitives (base box, thigh boxes, shank
    cylinders, foot spheres): the notes measured the full 44-collider set ~10% slower
    for no locomotion-relevant difference;
  * writes one fixed `<LEG>_FOOT` link per leg, placed at the foot sphere's centre,
    which the simulator uses as foot frame and foot collider;
  * names the root link `base_link` (REP 105) and gives every collider a `<visual>` of
    the same primitive, coloured by part (base, thighs, shanks, feet), so RViz and
    Foxglove draw exactly what collides (`add_visuals`);
  * shortens each shank cylinder at the foot end by the part that lies inside the foot
    sphere (to 1 mm inside its rim): the union of the two shapes is unchanged, but the
    cylinder's end no longer reaches the ground, so a standing or swinging shank is not
    a narrow-phase query against it every step (docs/benchmarks.md).

Run:  python3 assets/anymal_d/tools/simplify_urdf.py REFERENCE.urdf assets/anymal_d/anymal_d.urdf
      python3 assets/anymal_d/tools/simplify_urdf.py --visuals IN.urdf OUT.urdf
        (only the last two steps, on an already simplified URDF: root link renamed,
        visuals rebuilt from the colliders; inertials, joints and colliders untouched)
Needs numpy only.  The output is committed; rerun only when the reference changes.
"""
import copy
import sys
import xml.etree.ElementTree as ET

import numpy as np

LEGS = ["LF", "RF", "LH", "RH"]
PAYLOAD_JOINTS = {"inspection_payload_mount_to_pan", "inspection_payload_pan_to_tilt"}
EFFORT_LIMIT = 80.0
VELOCITY_LIMIT = 7.5


def rpy_to_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def matrix_to_rpy(m):
    pitch = np.arcsin(-np.clip(m[2, 0], -1.0, 1.0))
    if abs(np.cos(pitch)) > 1e-9:
        roll = np.arctan2(m[2, 1], m[2, 2])
        yaw = np.arctan2(m[1, 0], m[0, 0])
    else:
        roll = np.arctan2(-m[1, 2], m[1, 1])
        yaw = 0.0
    return roll, pitch, yaw


def origin_of(elem):
    """4x4 transform of an <origin> child (identity when absent)."""
    t = np.eye(4)
    o = elem.find("origin") if elem is not None else None
    if o is not None:
        xyz = [float(v) for v in o.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
        t[:3, :3] = rpy_to_matrix(*rpy)
        t[:3, 3] = xyz
    return t


def fmt(v):
    return " ".join(f"{x:.9g}" for x in v)


def trim_inside_sphere(t_cyl, r_cyl, length, sphere_center, r_sphere):
    """Shorten a cylinder whose end lies in a sphere by the part that is inside the sphere.

    With the end face's centre offset from the sphere centre by rho radially (and ~0
    along the axis), the end face's farthest rim point is rho + r_cyl from the axis
    through the sphere centre, so a slice at height h stays inside the sphere while
    h^2 + (rho + r_cyl)^2 <= r_sphere^2. Cutting that height less 1 mm (rounded down to
    1 mm) keeps the union of the two shapes as it was. Returns the new pose and length;
    any other arrangement is returned unchanged.
    """
    axis = t_cyl[:3, 2]
    center = t_cyl[:3, 3]
    for sign in (1.0, -1.0):
        end = center + sign * 0.5 * length * axis
        offset = end - sphere_center
        axial = abs(offset @ axis)
        rho = np.linalg.norm(offset - (offset @ axis) * axis)
        if axial < 1e-3 and rho + r_cyl < r_sphere:
            inside = np.sqrt(r_sphere**2 - (rho + r_cyl) ** 2) - axial
            cut = np.floor((inside - 1e-3) * 1e3) / 1e3
            if cut <= 0.0:
                break
            out = t_cyl.copy()
            out[:3, 3] = center - sign * 0.5 * cut * axis
            return out, length - cut
    return t_cyl, length


BASE_LINK = "base_link"
# (material, rgba) by the part a collider belongs to, from its collision name.
PART_COLOURS = [
    ("_foot", "foot_black", "0.08 0.08 0.08 1"),
    ("_shank", "shank_grey", "0.22 0.22 0.24 1"),
    ("_thigh", "thigh_red", "0.72 0.12 0.10 1"),
    ("", "base_grey", "0.35 0.36 0.38 1"),
]


def add_visuals(robot):
    """Rename the root link to BASE_LINK and give every collision a visual twin."""
    children = {j.find("child").get("link") for j in robot.findall("joint")}
    roots = [l for l in robot.findall("link") if l.get("name") not in children]
    if len(roots) != 1:
        raise SystemExit(f"expected one root link, found {[l.get('name') for l in roots]}")
    old_root = roots[0].get("name")
    roots[0].set("name", BASE_LINK)
    for j in robot.findall("joint"):
        if j.find("parent").get("link") == old_root:
            j.find("parent").set("link", BASE_LINK)
    for m in robot.findall("material"):
        robot.remove(m)
    for i, (_, name, rgba) in enumerate(PART_COLOURS):
        m = ET.Element("material", name=name)
        ET.SubElement(m, "color", rgba=rgba)
        robot.insert(1 + i, m)
    for link in robot.findall("link"):
        for v in link.findall("visual"):
            link.remove(v)
        for c in link.findall("collision"):
            cname = c.get("name", "")
            material = next(name for suffix, name, _ in PART_COLOURS if cname.endswith(suffix))
            v = ET.Element("visual", name=cname)
            v.append(copy.deepcopy(c.find("origin")))
            v.append(copy.deepcopy(c.find("geometry")))
            ET.SubElement(v, "material", name=material)
            link.insert(list(link).index(c), v)


def refresh_visuals(in_path, out_path):
    tree = ET.parse(in_path, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    add_visuals(tree.getroot())
    ET.indent(tree.getroot(), space="  ")
    tree.write(out_path, xml_declaration=True, encoding="utf-8")
    print(f"wrote {out_path}")


def main(ref_path, out_path):
    root = ET.parse(ref_path).getroot()
    links = {l.get("name"): l for l in root.findall("link")}
    joints = root.findall("joint")
    children = {}
    for j in joints:
        children.setdefault(j.find("parent").get("link"), []).append(j)

    def is_moving(j):
        return j.get("type") in ("revolute", "continuous") and j.get("name") not in PAYLOAD_JOINTS

    def collect(link_name, t_link):
        """All (link, transform-from-moving-link) reached through fixed joints."""
        out = [(link_name, t_link)]
        for j in children.get(link_name, []):
            if is_moving(j):
                continue
            out += collect(j.find("child").get("link"), t_link @ origin_of(j))
        return out

    def moving_joints_below(link_name, t_link):
        """Moving joints hanging from the fixed subtree of link_name, with their pose."""
        found = []
        for name, t in collect(link_name, t_link):
            for j in children.get(name, []):
                if is_moving(j):
                    found.append((j, t @ origin_of(j)))
        return found

    def lumped_inertial(link_name):
        total_m, weighted = 0.0, np.zeros(3)
        parts = []
        for name, t in collect(link_name, np.eye(4)):
            inert = links[name].find("inertial")
            if inert is None:
                continue
            m = float(inert.find("mass").get("value"))
            i = inert.find("inertia")
            ixx, ixy, ixz, iyy, iyz, izz = (float(i.get(k)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"))
            tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
            t_in = t @ origin_of(inert)
            rot = t_in[:3, :3]
            parts.append((m, t_in[:3, 3], rot @ tensor @ rot.T))
            total_m += m
            weighted += m * t_in[:3, 3]
        com = weighted / total_m
        inertia = np.zeros((3, 3))
        for m, p, tensor in parts:
            d = p - com
            inertia += tensor + m * (d @ d * np.eye(3) - np.outer(d, d))
        return total_m, com, inertia

    def collision_pose(link_name, t_link, shape_tag):
        """(transform, geometry element) of the first collision of the given shape."""
        for c in links[link_name].findall("collision"):
            g = c.find("geometry")[0]
            if g.tag == shape_tag:
                return t_link @ origin_of(c), g
        raise SystemExit(f"{link_name} has no {shape_tag} collision")

    def find_in_subtree(link_name, suffix):
        for name, t in collect(link_name, np.eye(4)):
            if name.endswith(suffix):
                return name, t
        raise SystemExit(f"no link ending in {suffix} below {link_name}")

    out = ET.Element("robot", name="anymal_d_simplified")
    out.append(ET.Comment(
        " Simplified ANYmal-D for the loco stack, generated by assets/anymal_d/tools/simplify_urdf.py "
        "from the reference description (BSD-3, ANYbotics): fixed sub-links lumped "
        "(mass, COM, inertia combined), primitive colliders with visuals of the same shapes, "
        "root link base_link, effort 80 Nm. "))

    def add_link(name, inertial, collisions):
        l = ET.SubElement(out, "link", name=name)
        if inertial is not None:
            m, com, inertia = inertial
            ie = ET.SubElement(l, "inertial")
            ET.SubElement(ie, "origin", xyz=fmt(com), rpy="0 0 0")
            ET.SubElement(ie, "mass", value=f"{m:.9g}")
            ET.SubElement(ie, "inertia", ixx=f"{inertia[0,0]:.9g}", ixy=f"{inertia[0,1]:.9g}",
                          ixz=f"{inertia[0,2]:.9g}", iyy=f"{inertia[1,1]:.9g}",
                          iyz=f"{inertia[1,2]:.9g}", izz=f"{inertia[2,2]:.9g}")
        for cname, t, tag, attrs in collisions:
            c = ET.SubElement(l, "collision", name=cname)
            ET.SubElement(c, "origin", xyz=fmt(t[:3, 3]), rpy=fmt(matrix_to_rpy(t[:3, :3])))
            g = ET.SubElement(c, "geometry")
            ET.SubElement(g, tag, **attrs)

    def add_joint(name, jtype, parent, child, t, axis=None, limit=None):
        j = ET.SubElement(out, "joint", name=name, type=jtype)
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=child)
        ET.SubElement(j, "origin", xyz=fmt(t[:3, 3]), rpy=fmt(matrix_to_rpy(t[:3, :3])))
        if axis is not None:
            ET.SubElement(j, "axis", xyz=fmt(axis))
        if limit is not None:
            ET.SubElement(j, "limit", lower=f"{limit[0]:.9g}", upper=f"{limit[1]:.9g}",
                          effort=f"{EFFORT_LIMIT:g}", velocity=f"{VELOCITY_LIMIT:g}")
            ET.SubElement(j, "dynamics", damping="0", friction="0")

    base_t, base_box = collision_pose("base", np.eye(4), "box")
    add_link("base", lumped_inertial("base"), [("base", base_t, "box", {"size": base_box.get("size")})])

    def walk(moving_link):
        for j, t_joint in moving_joints_below(moving_link, np.eye(4)):
            child = j.find("child").get("link")
            name = j.get("name")
            lim = j.find("limit")
            add_joint(name, "revolute", moving_link, child, t_joint,
                      axis=[float(v) for v in j.find("axis").get("xyz").split()],
                      limit=(float(lim.get("lower")), float(lim.get("upper"))))
            leg, kind = name.split("_")
            collisions = []
            if kind == "HFE":
                thigh, t = find_in_subtree(child, "thigh_fixed")
                ct, g = collision_pose(thigh, t, "box")
                collisions.append((f"{leg}_thigh", ct, "box", {"size": g.get("size")}))
            if kind == "KFE":
                foot, t_foot = find_in_subtree(child, "_FOOT")
                ct, g = collision_pose(foot, t_foot, "cylinder")
                sphere_t, sphere = collision_pose(foot, t_foot, "sphere")
                ct, length = trim_inside_sphere(ct, float(g.get("radius")), float(g.get("length")),
                                                sphere_t[:3, 3], float(sphere.get("radius")))
                collisions.append((f"{leg}_shank", ct, "cylinder",
                                   {"radius": g.get("radius"), "length": f"{length:.9g}"}))
            add_link(child, lumped_inertial(child), collisions)
            if kind == "KFE":
                ct, g = collision_pose(foot, t_foot, "sphere")
                foot_frame = np.eye(4)
                foot_frame[:3, 3] = ct[:3, 3]
                add_joint(f"{leg}_shank_to_foot", "fixed", child, f"{leg}_FOOT", foot_frame)
                add_link(f"{leg}_FOOT", None,
                         [(f"{leg}_foot", np.eye(4), "sphere", {"radius": g.get("radius")})])
            walk(child)

    walk("base")
    add_visuals(out)
    ET.indent(out, space="  ")
    ET.ElementTree(out).write(out_path, xml_declaration=True, encoding="utf-8")
    print(f"wrote {out_path}")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--visuals":
        refresh_visuals(sys.argv[2], sys.argv[3])
    elif len(sys.argv) == 3:
        main(sys.argv[1], sys.argv[2])
    else:
        raise SystemExit(__doc__)
