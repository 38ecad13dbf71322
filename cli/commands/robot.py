"""``boundary-learn robot info | pairs | init``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from boundary_learn.errors import ConfigError
from boundary_learn.robot import write_srdf
from boundary_learn_cli._common import (
    ForceOpt,
    ProfileOpt,
    RobotOpt,
    SrdfOpt,
    UrdfOpt,
    check_writable_dir,
    console,
    guard,
    print_json,
    profile_from_options,
    refuse_existing_file,
    robot_from_options,
)

app = typer.Typer(no_args_is_help=True,
                  help="Inspect a robot (profile, joints, limits, allowed link pairs); write a "
                  "profile for a new arm (robot init).")


def _fmt(x: float) -> str:
    return f"{x:g}" if math.isfinite(x) else "—"


def profile_facts(prof: Any, m: Any) -> dict[str, Any]:
    """The profile's facts as resolved for robot ``m``: home (rad), limits, EE, model files."""
    from boundary_learn.robot.profile import MODEL_KINDS

    return {
        "name": prof.name,
        "source": str(prof.source) if prof.source else None,
        "description": prof.description,
        "end_effector": m.end_effector,
        "home": prof.home_q(m).tolist(),
        "home_is_default": prof.home is None,
        "limits": prof.arm_limits(m).to_dict(),
        "models": {k: prof.model_file(k) for k in MODEL_KINDS},
        "bundled_models": {k: str(prof.model_path(k)) for k in MODEL_KINDS
                           if prof.model_path(k).is_file()},
        "sphere_links": list(prof.sphere_links) if prof.sphere_links is not None else None,
        "scenarios": sorted(prof.scenarios),
        "sha256": prof.sha256(),
    }


@app.command("info")
@guard
def info(
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    srdf: SrdfOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Profile (home, limits, end effector, model files), joints, collision links, pairs."""
    from boundary_learn.intake.pairs import always_colliding_pairs
    from boundary_learn.robot.never_pairs import never_colliding_pairs

    prof, m = robot_from_options(robot, profile, urdf, srdf)
    facts = profile_facts(prof, m)
    always = always_colliding_pairs(m)
    # proofs (branch and bound over the joints between the links, cached by URDF/mesh content)
    never = never_colliding_pairs(m)
    if as_json:
        print_json(
            {
                **m.identity(),
                "urdf": str(m.urdf_path),
                "srdf": str(m.srdf_path) if m.srdf_path else None,
                "effort": m.effort.tolist(),
                "velocity": m.velocity.tolist(),
                "continuous_joints": continuous_joints(m),
                "collision_links": m.collision_links,
                "allowed_pairs": [list(p) for p in m.allowed_pairs],
                "pair_counts": {
                    "total": len(m.all_pairs),
                    "disabled": len(m.all_pairs) - len(m.allowed_pairs),
                    "allowed": len(m.allowed_pairs),
                    "srdf_entries_without_geometry": len(set(m.disabled_pairs)
                                                         - set(m.all_pairs)),
                },
                "disabled_pairs": {f"{a} {b}": r for (a, b), r in m.disabled_pairs.items()},
                "auto_disabled_pairs": {
                    f"{a} {b}": r for (a, b), r in m.auto_disabled_pairs.items()
                },
                "always_colliding_allowed_pairs": {f"{a} {b}": f for (a, b), f in
                                                   always.items()},
                # allowed pairs proven never in collision anywhere in the joint range (at most
                # 2 joints between the links; boundary_learn.robot.never_pairs): their proofs
                "never_colliding_pairs": [p.to_dict() for p in never],
                "end_effector": m.end_effector,
                "profile": facts,
            }
        )
        return
    src = facts["source"] or "(built from --urdf: defaults everywhere)"
    console.print(f"[bold]{m.name}[/]  profile {src}", highlight=False)
    if prof.description:
        console.print(prof.description, highlight=False)
    console.print(f"URDF {m.urdf_path}  (sha256 {m.urdf_sha256[:16]}…)", highlight=False)
    console.print(f"SRDF {m.srdf_path or '(none: all pairs checked)'}", highlight=False)
    lim = prof.arm_limits(m)
    home = facts["home"]
    cont = set(continuous_joints(m))
    t = Table("#", "joint", "lower", "upper", "home", "velocity", "accel.", "jerk", "torque",
              "torque rate", title="actuated joints (rad, rad/s, rad/s², rad/s³, N·m, N·m/s)")
    for i, n in enumerate(m.joint_names):
        t.add_row(
            str(i), n + (" (continuous)" if n in cont else ""), f"{m.lower[i]:+.4f}",
            f"{m.upper[i]:+.4f}", f"{home[i]:+.4f}", _fmt(lim.velocity[i]),
            _fmt(lim.acceleration[i]), _fmt(lim.jerk[i]), _fmt(lim.torque[i]),
            _fmt(lim.torque_rate[i]),
        )
    console.print(t)
    console.print(f"limits source: {lim.source} (— = unknown, not checked)"
                  + ("; home: middle of the joint range (the profile sets none)"
                     if facts["home_is_default"] else ""), highlight=False)
    if m.spec.locked_joints:
        console.print(f"locked joints: {m.spec.locked_joints}", highlight=False)
    lt = Table("link", "pieces", "triangles", "watertight", "source", title="collision links")
    for n, g in m.geometry.items():
        closed = all(p.is_watertight for p in g.pieces)
        lt.add_row(n, str(len(g.pieces)), str(len(g.mesh.faces)), "yes" if closed else "[red]no[/]",
                   Path(g.sources[0]).name)
    console.print(lt)
    n_all, n_ok = len(m.all_pairs), len(m.allowed_pairs)
    geomless = len(set(m.disabled_pairs) - set(m.all_pairs))
    console.print(
        f"pairs of collision links: {n_all} total, {n_all - n_ok} disabled, "
        f"[bold]{n_ok} allowed[/] (checked)"
        + (f"; {geomless} further SRDF entries name links without collision geometry"
           if geomless else "") + ":"
    )
    for a, b in m.allowed_pairs:
        console.print(f"  {a} — {b}")
    console.print("allowed pairs proven never in collision in the joint range (≤ 2 joints "
                  "between the links; each with a proven lower bound of its distance): "
                  f"{len(never)}" + (":" if never else ""), highlight=False)
    for p in never:
        console.print(f"  {p.line()}", highlight=False)
    for (a, b), why in m.auto_disabled_pairs.items():
        console.print(f"[yellow]disabled automatically[/]: {a} — {b}: {why}", highlight=False)
    for (a, b), f in always.items():
        console.print(f"[yellow]warning[/]: allowed pair {a} — {b} is in contact in "
                      f"{100 * f:.0f} % of random configurations; disable it in the SRDF "
                      "(sampling disables it automatically)", highlight=False)
    console.print(f"end effector: {m.end_effector}", highlight=False)
    console.print("model files (in --model-dir, else bundled): " + ", ".join(
        f"{k} {v}{'' if prof.model_path(k).is_file() else ' (not bundled)'}"
        for k, v in facts["models"].items()), highlight=False)
    if facts["sphere_links"] is not None:
        console.print(f"JSDF sphere bodies: {', '.join(facts['sphere_links'])}", highlight=False)
    if facts["scenarios"]:
        console.print(f"scenarios placed for this arm: {', '.join(facts['scenarios'])}",
                      highlight=False)


@app.command("pairs")
@guard
def pairs(
    out: Annotated[Path, typer.Option("--out", help="SRDF file to write.")],
    robot: RobotOpt = None,
    profile: ProfileOpt = None,
    urdf: UrdfOpt = None,
    samples: Annotated[
        int, typer.Option("--samples", min=1, help="Random configurations ('Never' test).")
    ] = 10_000,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
) -> None:
    """Compute disabled pairs MoveIt-style (Adjacent, Default, Always, Never) → SRDF (the robot's
    own SRDF, if any, is ignored)."""
    from boundary_learn.intake.pairs import compute_disabled_pairs

    if out.is_dir():
        raise ConfigError(f"--out {out} is a directory; give the SRDF file to write")
    if out.exists() and not force:
        raise ConfigError(f"{out} exists; pass --force to overwrite it")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    check_writable_dir(out.parent)
    from boundary_learn.robot.model import RobotModel

    # the robot's own (or cached computed) SRDF is not read: every pair is checked here
    m = RobotModel(profile_from_options(robot, profile, urdf, None).spec())
    with console.status(f"checking {len(m.all_pairs)} pairs in {samples} configurations…"):
        rep = compute_disabled_pairs(m, n_samples=samples, seed=seed)
    write_srdf(
        out,
        m.name,
        rep.disabled,
        comment=f"generated by boundary-learn robot pairs: {samples} samples, seed {seed}",
    )
    n_allowed = len(m.all_pairs) - len(rep.disabled)
    console.print(
        f"wrote {out}: {len(rep.disabled)} disabled pairs {rep.reasons()}, "
        f"{n_allowed} pairs left to check"
    )


# ------------------------------------------------------------------------------------ init
def continuous_joints(m: Any) -> list[str]:
    """Actuated joints of type ``continuous`` in the URDF (no position limit: the toolkit samples
    and trains them on [-π, π])."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(m.urdf_path).getroot()
    except (ET.ParseError, OSError):  # pragma: no cover - the model was read from it
        return []
    cont = {j.get("name") for j in root.iter("joint") if j.get("type") == "continuous"}
    return [n for n in m.joint_names if n in cont]


def moving_collision_links(m: Any) -> list[str]:
    """Collision links whose pose depends on q (an actuated or mimic joint on the path to the
    root): the bodies of the analytic sphere JSDF."""
    tree = m.tree
    moving = []
    for name in m.collision_links:
        i = tree.link_index(name)
        moves = False
        while i > 0:
            if tree.q_index[i] >= 0 or tree.mimic_index[i] >= 0:
                moves = True
                break
            i = int(tree.parent[i])
        if moves:
            moving.append(name)
    return moving


def _location(path: Path, profile_dir: Path) -> str:
    """How the profile names ``path``: ``erd:…`` inside example-robot-data, relative inside the
    profile's folder, else absolute."""
    from boundary_learn.errors import RobotModelError
    from boundary_learn.robot.assets import example_robot_data_root

    p = path.resolve()
    try:
        return "erd:" + str(p.relative_to(example_robot_data_root().resolve()))
    except (ValueError, RobotModelError):
        pass
    try:
        return str(p.relative_to(profile_dir.resolve()))
    except ValueError:
        return str(p)


def _parse_locks(locks: list[str] | None) -> list[tuple[str, float]]:
    """``--lock JOINT=VALUE`` options as (joint, value) pairs, in the order given (a joint given
    twice is caught by :func:`~boundary_learn.robot.profile.check_locked_joints`)."""
    out: list[tuple[str, float]] = []
    for s in locks or []:
        name, sep, val = s.partition("=")
        try:
            v = float(val)
        except ValueError:
            v = math.nan
        if not sep or not name.strip() or not math.isfinite(v):
            raise ConfigError(f"--lock must be JOINT=VALUE (rad or m), got {s!r}")
        out.append((name.strip(), v))
    return out


def _urdf_limits(m: Any) -> tuple[dict[str, Any], list[str]]:
    """``[limits]`` from the URDF's ``<limit velocity effort>`` (a field only when every joint
    has a positive finite value) and notes on what is unknown."""
    limits: dict[str, Any] = {}
    notes = []
    for field_, arr, attr in (("velocity", m.velocity, "velocity"),
                              ("torque", m.effort, "effort")):
        ok = [bool(math.isfinite(float(x)) and x > 0) for x in arr]
        if all(ok):
            limits[field_] = tuple(round(float(x), 6) for x in arr)
        else:
            bad = [n for n, g in zip(m.joint_names, ok, strict=True) if not g]
            notes.append(f"{field_}: the URDF gives no positive <limit {attr}> for "
                         f"{', '.join(bad)}: unknown (not checked); add limits.{field_}")
    fields = " and ".join(k for k in ("velocity", "torque") if k in limits) or "none"
    limits["source"] = (f"URDF {m.urdf_path.name} <limit velocity/effort> ({fields}); "
                        "acceleration, jerk and torque rate unknown (not checked): replace with "
                        "the vendor's datasheet values")
    return limits, notes


@app.command("init")
@guard
def init(
    urdf: Annotated[Path, typer.Option("--urdf", help="The robot's URDF (meshes resolved).")],
    out: Annotated[Path, typer.Option("--out", help="Profile file to write (.toml).")],
    srdf: Annotated[
        Path | None,
        typer.Option("--srdf", help="SRDF with disable_collisions (default: computed "
                     "MoveIt-style and written beside --out as <stem>.srdf)."),
    ] = None,
    name: Annotated[
        str | None, typer.Option("--name", help="Robot name (default: the URDF's).")
    ] = None,
    end_effector: Annotated[
        str | None,
        typer.Option("--end-effector", help="Task frame (default: the last link moved by the "
                     "last joint)."),
    ] = None,
    lock: Annotated[
        list[str] | None,
        typer.Option("--lock", help="JOINT=VALUE: hold a joint fixed (rad or m; repeatable), "
                     "e.g. gripper fingers."),
    ] = None,
    samples: Annotated[
        int, typer.Option("--samples", min=1, help="Random configurations for the computed "
                          "pairs (no --srdf).")
    ] = 10_000,
    seed: Annotated[int, typer.Option(help="Random seed of the computed pairs.")] = 0,
    force: ForceOpt = False,
) -> None:
    """Write a robot profile for a new arm: URDF limits, home (the most manipulable
    collision-free sample), end effector, JSDF bodies, model file names, the allowed pairs;
    prints the intake report."""
    from boundary_learn.errors import RobotModelError, SrdfError
    from boundary_learn.intake.pairs import compute_disabled_pairs
    from boundary_learn.robot.model import RobotModel
    from boundary_learn.robot.profile import (
        RobotProfile,
        check_locked_joints,
        check_robot_name,
        missing_file_message,
    )

    # Everything is checked before anything is written: a refused init leaves no file behind.
    if out.suffix != ".toml":
        raise ConfigError(f"--out must name a .toml file, got {out}")
    if seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    if name is not None:
        check_robot_name(name)
    refuse_existing_file(out, force, "profile")
    gen_srdf = out.with_suffix(".srdf") if srdf is None else None
    if gen_srdf is not None:
        refuse_existing_file(gen_srdf, force, "SRDF")
    if srdf is not None and not srdf.is_file():
        raise SrdfError(missing_file_message("SRDF", srdf))
    if not urdf.is_file():
        raise RobotModelError(missing_file_message("URDF", urdf))
    check_writable_dir(out.parent)
    locks = check_locked_joints(urdf, _parse_locks(lock))
    m = RobotModel.from_urdf(urdf.resolve(), srdf.resolve() if srdf else None,
                             locked_joints=locks, name=name, end_effector=end_effector)
    if name is None:
        try:
            check_robot_name(m.name, "the URDF's robot name")
        except ConfigError as e:
            raise ConfigError(f"{e}; pass --name NAME") from None
    if m.end_effector not in m.tree.link_names:
        raise ConfigError(f"--end-effector {m.end_effector!r} is not a link of {urdf.name} "
                          f"(links: {', '.join(m.tree.link_names[-6:])}, …)")
    _check_end_effector_moves(m, end_effector is not None)
    rep = None
    if gen_srdf is not None:
        with console.status(f"computing allowed pairs: {len(m.all_pairs)} pairs in {samples} "
                            "configurations…"):
            rep = compute_disabled_pairs(m, n_samples=samples, seed=seed)
        m = m.with_disabled_pairs(rep.disabled)
    limits, limit_notes = _urdf_limits(m)
    srdf_file = gen_srdf if gen_srdf is not None else srdf
    models = {k: f"{m.name}_{k}.npz" for k in ("sca", "sca_distance", "jsdf")}
    models |= {"sca_control": models["sca"], "jsdf_control": models["jsdf"]}
    from boundary_learn.intake.arm_tables import choose_home

    home_q, home_facts = choose_home(m, seed=seed)
    from boundary_learn.intake.arm_tables import campaign_table

    camp, camp_facts = campaign_table(m, home_q, seed=seed)
    from boundary_learn.intake.arm_tables import workspace_table

    work, work_facts = workspace_table(m, home_q)
    prof = RobotProfile(
        name=m.name,
        description=f"{m.name}, {m.n_joints} DoF, from {m.urdf_path.name} (boundary-learn robot "
        "init: URDF limits, home = the most manipulable collision-free sample)",
        urdf=_location(m.urdf_path, out.parent),
        srdf=_location(srdf_file, out.parent) if srdf_file is not None else None,
        end_effector=m.end_effector,
        home=tuple(round(float(x), 6) for x in home_q),
        locked_joints=locks,
        limits=limits,
        models=models,
        sphere_links=tuple(moving_collision_links(m)),
        campaign=camp,
        workspace=work,
    )
    written: list[Path] = []
    try:
        if gen_srdf is not None and rep is not None:
            write_srdf(gen_srdf, m.name, rep.disabled,
                       comment=f"generated by boundary-learn robot init: {samples} samples, "
                       f"seed {seed}")
            written.append(gen_srdf)
        prof.save(out, force=force)
        written.append(out)
        back = RobotProfile.load(out)
        if back.to_dict() != prof.to_dict():  # pragma: no cover - a writer bug, not user input
            raise RuntimeError(f"{out} does not read back as written")
    except BaseException:
        for p in written:  # a half-written profile is worse than none
            p.unlink(missing_ok=True)
        raise
    _intake_report(m, prof, out, rep, gen_srdf, limit_notes, home_facts, camp_facts)
    if work:
        console.print(f"floor: the home pose reaches {work_facts['home_lowest_point_m']:+.3f} m, "
                      "below the base frame's z = 0, so that plane is no floor; [workspace] "
                      f"floor_z = {work['floor_z']} m (below the home pose). Set the real floor "
                      "there when it is known.", highlight=False, markup=False)


def _check_end_effector_moves(m: Any, given: bool) -> None:
    """Refuse an end effector that no joint moves (the base, a world link): its Jacobian is zero,
    so there is no task space, no manipulability and no home pose to choose."""
    tree = m.tree
    if _moved(tree, tree.link_index(m.end_effector)):
        return
    opt = f"--end-effector {m.end_effector!r}" if given else f"the end effector {m.end_effector!r}"
    moving = [n for k, n in enumerate(tree.link_names) if _moved(tree, k)]
    raise ConfigError(f"{opt} is not moved by any joint (it is rigidly attached to the base); "
                      "choose a link at the end of the arm, e.g. "
                      f"{', '.join(moving[-3:]) or 'one after the last joint'}")


def _moved(tree: Any, i: int) -> bool:
    while i > 0:
        if tree.q_index[i] >= 0 or tree.mimic_index[i] >= 0:
            return True
        i = int(tree.parent[i])
    return False


def _intake_report(m: Any, prof: Any, out: Path, rep: Any, gen_srdf: Path | None,
                   limit_notes: list[str], home_facts: dict[str, float],
                   camp_facts: dict[str, float]) -> None:
    console.print(f"wrote [bold]{out}[/]: robot {m.name}, {m.n_joints} joints "
                  f"({', '.join(m.joint_names)}), end effector {m.end_effector}", highlight=False)
    if rep is not None:
        n_allowed = len(m.all_pairs) - len(rep.disabled)
        console.print(f"wrote {gen_srdf}: {len(rep.disabled)} disabled pairs {rep.reasons()} "
                      f"({rep.n_samples} configurations), {n_allowed} of {len(m.all_pairs)} "
                      "pairs left to check", highlight=False)
        for d in rep.disabled:
            if d.reason == "Always":
                f = rep.contact_fraction.get(d.key, 1.0)
                console.print(f"  disabled (Always): {d.link1} — {d.link2}: in contact in "
                              f"{100 * f:.0f} % of the configurations", highlight=False)
    in_srdf = {d.key: d.reason for d in rep.disabled} if rep is not None else {}
    for key, why in m.auto_disabled_pairs.items():
        where = (f" (in the written SRDF as {in_srdf[key]})" if key in in_srdf
                 else " (disabled on every load)")
        console.print(f"[yellow]disabled automatically[/]: {key[0]} — {key[1]}: {why}{where}",
                      highlight=False)
    cont = continuous_joints(m)
    if cont:
        console.print(f"continuous joints (no position limit; sampled and trained on [-π, π]): "
                      f"{', '.join(cont)}", highlight=False)
    from boundary_learn.sampling.jsdf import jsdf_geometry_notes

    open_meshes = [f"{n} ({Path(src).name})" for n, g in m.geometry.items()
                   for p, src in zip(g.pieces, g.sources, strict=True) if not p.is_watertight]
    if open_meshes:
        console.print(f"[yellow]collision meshes not watertight after repair[/]: "
                      f"{', '.join(open_meshes)} (collision sampling is unaffected)",
                      highlight=False)
        for note in jsdf_geometry_notes(m):
            console.print(f"  JSDF: {note}", highlight=False)
    else:
        console.print("collision meshes: all watertight (after repair)", highlight=False)
    for note in limit_notes:
        console.print(f"[yellow]limits[/]: {note}", highlight=False)
    console.print(
        f"home: {list(prof.home)} — the most manipulable of {home_facts['candidates']:.0f} "
        f"seeded collision-free samples (MI {home_facts['mi_m3']:.3g} m³, self distance "
        f"{100 * home_facts['self_distance_m']:.1f} cm, end effector "
        f"{home_facts['ee_height_m']:.2f} m above the base); edit `home` to taste",
        highlight=False)
    console.print(f"JSDF sphere bodies: {', '.join(prof.sphere_links or ())}", highlight=False)
    c = prof.campaign
    console.print(
        f"campaign (measured on {100 * camp_facts['free_fraction']:.0f} % collision-free "
        f"samples): reach {c['reach_m']} m, MI floor {c['sa_floor']} m³ (10th percentile; "
        f"median {camp_facts['mi_median_m3']:.3g}) + start margin {c['start_mi_margin']}, start "
        f"self distance ≥ {c['start_self_margin_m']} m, spheres {c['sphere_radius_m']} m",
        highlight=False)
    console.print("model files: " + ", ".join(sorted(set(prof.models.values()))),
                  highlight=False)
    console.print(f"next: boundary-learn robot info --profile {out}; boundary-learn sample "
                  f"self-collision --profile {out} --out DIR", highlight=False)
