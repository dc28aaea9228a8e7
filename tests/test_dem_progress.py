"""Progress lines of long LIGGGHTS runs (multiscale.dem.runner.LogWatch, StepProgress), on a log written
the way LIGGGHTS writes it (header lines with numbers, then thermo rows), without LIGGGHTS."""
import io
import time

from multiscale.dem.runner import LogWatch, StepProgress, _thermo_step


def test_thermo_rows_only():
    assert _thermo_step("  400 atoms") is None                     # header lines are not rows
    assert _thermo_step("Step Atoms KinEng c_erot f_xlo[7]") is None
    assert _thermo_step("12000 400 1.5e-09 2e-10 -0.0041 0.0041") == 12000


def test_watch_reports_steps_since_the_first_row(tmp_path):
    log = tmp_path / "log.lammps"
    seen = []
    w = LogWatch(log, seen.append, interval=0.05)
    with open(log, "w") as f:
        f.write("LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0)\n  400 atoms\n")
        for step in range(5000, 9001, 1000):
            f.write(f"{step} 400 1e-09 1e-10 -0.004 0.004\n")
            f.flush()
            time.sleep(0.12)
        f.write("4000")            # a partial line is not read
        f.flush()
        time.sleep(0.12)
    w.stop()
    assert seen and seen[-1] == 4000 and all(a <= b for a, b in zip(seen, seen[1:]))


def test_progress_lines_with_estimate():
    out = io.StringIO()
    p = StepProgress("dem triaxial", 1000, quiet_s=0.0, every_s=0.0, stream=out)
    p.t0 -= 10.0                   # 10 s elapsed at 250 steps: 30 s left at a constant rate
    p(250)
    assert out.getvalue().startswith("[dem triaxial] step 250/1000 (25 %), 10 s, ~30 s left")
    q = StepProgress("dem prepare", None, at_most=400000, stream=out)
    q(100)                         # within the first quiet_s seconds: silent
    assert out.getvalue().count("\n") == 1
