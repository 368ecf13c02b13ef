"""A scene is data (issue 13; issue 25, kind 4): its [solver] options never load code and
never reach a file outside the output folder, by any route: a viewer's path (also through
a symlink, planted before the scene is read or after), an option that writes a file of its
own, MUMPS's Fortran output units and out-of-core factors. A resolved scene runs again."""

import os

import pytest
from helpers import GLOBAL_SCENE, write_scene
from mpi4py import MPI

from granfem import scene as scenes
from granfem.errors import InputError
from granfem.study import run

SCENE = GLOBAL_SCENE
# a scene read in this process alone (its own tmp_path): no collective code, the one-rank pass
SERIAL = pytest.mark.serial


def error_of(tmp_path, options: str) -> InputError:
    path = tmp_path / "s.toml"
    path.write_text(f"[packing]\nfile = 'p.h5'\n[output]\ndir = 'out'\n[solver]\n"
                    f"options = {options}\n")
    with pytest.raises(InputError) as info:
        scenes.load(path)
    return info.value


@SERIAL
@pytest.mark.parametrize("options, word", [
    ("{ ksp_type = 'python', ksp_python_type = 'mod.Ctx' }", "python"),
    ("{ pc_type = 'python' }", "python"),
    ("{ ksp_view = 'ascii:/tmp/granfem-overwritten' }", "inside the output folder"),
    ("{ ksp_monitor = 'ascii:../outside.txt' }", "inside the output folder"),
    ("{ options_file = 'x.opts' }", "families"),
    ("{ pc_factor_mat_solver_type = 'a;b' }", "plain word"),
    ("{ ksp_view = 'draw' }", "draw"),
    ("{ ksp_monitor = 'socket:localhost:5005' }", "socket"),
    ("{ mat_mumps_dll = 'x.so' }", "dll"),
    ("{ sub_ksp_python_type = 'mod.Ctx' }", "python"),
    ("{ mg_levels_options_file = 'x.opts' }", "families"),
    ("{ sub_foo = 1 }", "families"),
    # MUMPS's Fortran units: fort.79 in the working folder; out-of-core factors in /tmp
    ("{ mat_mumps_icntl_2 = 79, mat_mumps_icntl_4 = 3 }", "fort.N"),
    ("{ mat_mumps_icntl_1 = 7 }", "fort.N"),
    ("{ mat_mumps_icntl_3 = '79' }", "fort.N"),
    ("{ mat_mumps_icntl_3 = 6.5 }", "fort.N"),
    ("{ sub_mat_mumps_icntl_2 = 12 }", "fort.N"),
    ("{ mg_coarse_mat_mumps_icntl_1 = true }", "fort.N"),
    ("{ mat_mumps_icntl_22 = 1 }", "out-of-core"),
    ("{ mat_mumps_icntl_22 = '1' }", "out-of-core"),
    ("{ sub_mat_mumps_icntl_22 = 2 }", "out-of-core"),
    ("{ pc_bddc_dirichlet_mat_mumps_icntl_2 = 79 }", "fort.N"),  # BDDC's inner MUMPS
    ("{ pc_bddc_coarse_mat_mumps_icntl_22 = 1 }", "out-of-core"),
    ("{ pc_bddc_neumann_mat_mumps_ooc_tmpdir = 'here' }", "writes no file"),
    # options that write a file of their own choosing, whatever the value
    ("{ mat_mumps_ooc_tmpdir = 'here' }", "writes no file"),
    ("{ mat_factor_dump_on_error = true }", "writes no file"),
    ("{ pc_mg_dump_binary = true }", "writes no file"),
    ("{ pc_asm_print_subdomains = 'subdomains.txt' }", "writes no file"),
    ("{ mg_levels_pc_gasm_print_subdomains = 'x' }", "writes no file"),
    ("{ pc_nn_save_coarse_matrix = true }", "writes no file"),
    # a viewer without a file writes PETSc's default file (binaryoutput) in the working folder
    ("{ ksp_view_mat = 'binary' }", "with a file name"),
    ("{ ksp_view_mat = 'binary:' }", "with a file name"),
    ("{ ksp_view_rhs = 'hdf5::native' }", "with a file name"),
    ("{ ksp_converged_rate = 'vtk' }", "with a file name"),
    ("{ ksp_final_residual = 'binary' }", "with a file name"),  # any option, by its value
    # granfem's own files, hidden names, ':' in a name
    ("{ ksp_view = 'ascii:results.json' }", "granfem's own"),
    ("{ ksp_view = 'ascii:.granfem.lock' }", "not starting with '.'"),
    ("{ ksp_monitor = 'ascii:logs/.hidden' }", "not starting with '.'"),
    ("{ ksp_monitor = 'ascii:-rf' }", "not starting with '.' or '-'"),
])
def test_options_that_load_code_or_reach_outside_are_refused(tmp_path, options, word):
    err = error_of(tmp_path, options)
    assert err.field.startswith("solver.options.") and word in err.expected, err


@SERIAL
@pytest.mark.parametrize("options", [
    "{ mat_mumps_icntl_2 = 6, mat_mumps_icntl_4 = 3 }",  # diagnostics on standard output
    "{ mat_mumps_icntl_1 = 0, mat_mumps_icntl_2 = -1, mat_mumps_icntl_3 = '6' }",
    "{ mat_mumps_icntl_22 = 0, mat_mumps_icntl_14 = 50, mat_mumps_icntl_24 = 1 }",
    "{ ksp_view = 'ascii::ascii_info', ksp_monitor = 'ascii', ksp_converged_reason = true }",
])
def test_options_that_print_or_write_nothing_are_allowed(tmp_path, options):
    path = tmp_path / "s.toml"
    path.write_text(f"[packing]\nfile = 'p.h5'\n[solver]\noptions = {options}\n")
    assert scenes.load(path)["solver"]["options"]


@SERIAL
def test_inner_solver_options_are_allowed(tmp_path):
    options = {"ksp_type": "cg", "pc_type": "bjacobi", "sub_pc_type": "icc",
               "mg_levels_ksp_type": "chebyshev", "mg_levels_sub_pc_type": "sor",
               "mg_coarse_pc_type": "redundant"}
    assert scenes.solver_options("s.toml", options, tmp_path) == options


@SERIAL
def test_viewer_files_stay_relative_and_go_to_the_output_folder(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[packing]\nfile = 'p.h5'\n[output]\ndir = 'out'\n[solver]\n"
                    "options = { ksp_view = 'ascii:view.txt', ksp_monitor = true, "
                    "ksp_view_mat = 'binary:logs/K.bin:native', ksp_type = 'cg', "
                    "ksp_rtol = 1e-9 }\n")
    scene = scenes.load(path)
    assert scene["solver"]["options"] == {
        "ksp_view": "ascii:view.txt", "ksp_monitor": "", "ksp_view_mat":
        "binary:logs/K.bin:native", "ksp_type": "cg", "ksp_rtol": 1e-9}
    out = tmp_path / "out"
    assert scenes.petsc_options(scene) == {
        "ksp_view": f"ascii:{out / 'view.txt'}", "ksp_monitor": "",
        "ksp_view_mat": f"binary:{out / 'logs' / 'K.bin'}:native", "ksp_type": "cg",
        "ksp_rtol": 1e-9}
    assert (out / "logs" / "K.bin").is_file() and (out / "logs" / "K.bin.info").is_file()


@SERIAL
@pytest.mark.parametrize("planted", ["link", "link/keep.txt", "keep.txt.info"])
def test_a_symlink_in_the_output_folder_cannot_lead_a_viewer_outside(tmp_path, planted):
    """out/link -> elsewhere (a folder or a file; a binary viewer's NAME.info too): refused
    when the scene is read, and when it is planted after (at run time)."""
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("keep")
    (elsewhere / "keep.txt.info").write_text("keep")
    out = tmp_path / "out"
    out.mkdir()
    name = "link/keep.txt" if planted.startswith("link") else "keep.txt"
    target = {"link": elsewhere, "link/keep.txt": elsewhere,
              "keep.txt.info": elsewhere / "keep.txt.info"}[planted]
    link = out / ("link" if planted.startswith("link") else planted)
    os.symlink(target, link)
    options = f"{{ ksp_view_mat = 'binary:{name}' }}"
    err = error_of(tmp_path, options)
    assert "symlink" in err.expected and err.field == "solver.options.ksp_view_mat"
    os.remove(link)  # a scene read while the folder was clean, the symlink planted after
    path = tmp_path / "s.toml"
    scene = scenes.load(path)
    os.symlink(target, link)
    with pytest.raises(InputError) as info:
        scenes.petsc_options(scene)
    assert "symlink" in info.value.expected
    assert (elsewhere / "keep.txt").read_text() == "keep"
    assert (elsewhere / "keep.txt.info").read_text() == "keep"


@SERIAL
def test_a_hard_link_in_the_output_folder_cannot_lead_a_viewer_outside(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "keep.txt").write_text("keep")
    os.link(tmp_path / "keep.txt", tmp_path / "out" / "keep.txt")
    err = error_of(tmp_path, "{ ksp_view = 'ascii:keep.txt' }")
    assert "hard link" in err.expected
    assert (tmp_path / "keep.txt").read_text() == "keep"


@SERIAL
def test_a_viewer_file_that_is_a_folder_is_an_input_error(tmp_path):
    (tmp_path / "out" / "r.txt").mkdir(parents=True)
    path = tmp_path / "s.toml"
    path.write_text("[packing]\nfile = 'p.h5'\n[output]\ndir = 'out'\n[solver]\n"
                    "options = { ksp_converged_reason = 'ascii:r.txt' }\n")
    with pytest.raises(InputError) as info:
        scenes.petsc_options(scenes.load(path))
    assert "folder" in info.value.expected


def test_a_resolved_scene_with_viewers_runs_again(shared_tmp):
    """scene.resolved.toml keeps a viewer's file relative to the output folder: it runs
    again, and writes its viewers again, in that folder."""
    text = SCENE + ("[solver]\noptions = { ksp_converged_reason = 'ascii:logs/r.txt', "
                    "ksp_view = 'ascii:view.txt' }\n")
    path = write_scene(shared_tmp, text)
    first = run(scenes.load(path), fresh=True)
    out = shared_tmp / "out"
    reason = (out / "logs" / "r.txt").read_text()
    assert "converged" in reason.lower() and (out / "view.txt").stat().st_size > 0
    MPI.COMM_WORLD.Barrier()
    again = run(scenes.load(out / "scene.resolved.toml"), fresh=True)
    assert again[0]["K"] == first[0]["K"]
    assert "converged" in (out / "logs" / "r.txt").read_text().lower()


def test_scene_options_petsc_never_used_are_warned_of(shared_tmp, capsys):
    """A misspelled option (ksp_tpye), one of a solver that is never made (sub_pc_type
    without block Jacobi) or one the solver ignores (ksp_rtol: preonly reads no tolerance)
    is named once in the log and in results.json's warnings, as PETSc's -options_left would;
    options that were read (MUMPS's ICNTL(14)) are not."""
    import json

    text = SCENE.replace("[0.5]", "[0.5, 1.0]") + (
        "[solver]\noptions = { ksp_tpye = 'cg', sub_pc_type = 'ilu', ksp_rtol = 1e-9, "
        "mat_mumps_icntl_14 = 80 }\n")
    path = write_scene(shared_tmp, text)
    run(scenes.load(path), fresh=True)
    warnings = json.loads((shared_tmp / "out" / "results.json").read_text())["metadata"][
        "warnings"]
    unused = [w for w in warnings if "never used by PETSc" in w]
    assert unused == ["scene [solver] options never used by PETSc: ksp_tpye, sub_pc_type, "
                      "ksp_rtol"]
    if MPI.COMM_WORLD.Get_rank() == 0:
        assert capsys.readouterr().out.count("never used by PETSc: ksp_tpye") == 1
