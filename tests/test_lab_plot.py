"""prediction.png of a lab prediction: points off the plot's scale are marked and noted (issue 13, s. 4)."""
import numpy as np

from multiscale.lab import predict


def test_off_scale_points_marked_and_noted(tmp_path, monkeypatch):
    figs = []
    import matplotlib.pyplot as plt
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig) if hasattr(fig, "axes") else None)
    ax_strain = np.linspace(0, 0.1, 11)
    sr = np.array([1, 2, 5, 11.9, 12.5, 30, 100, 100, 100, 40, 8.0])
    comp = {"eps_zz": ax_strain, "sr_measured": np.full(11, 3.0), "sr_predicted": sr,
            "eps_v_measured": np.zeros(11), "eps_v_predicted": np.zeros(11)}
    summ = {"rms_stress_ratio_error": 50.0, "rms_volumetric_strain_error": 0.0, "capped_points": 3}
    predict.plot_prediction(tmp_path / "p.png", [("dp", comp, summ)])
    assert (tmp_path / "p.png").stat().st_size > 1000
    top = figs[0].axes[0]
    note = " ".join(t.get_text() for t in top.texts)
    assert "6 of 11 predicted points above 12" in note and "3 of them at the cap 100" in note
    marks = [ln for ln in top.lines if ln.get_marker() == "^"]
    assert len(marks) == 1 and np.allclose(marks[0].get_xdata(), 100 * ax_strain[sr > 12])
    assert np.all(marks[0].get_ydata() == predict.PLOT_CAP)
    assert "capped at 12" in top.get_ylabel()
    # a prediction on the scale gets no note and no markers
    figs.clear()
    comp["sr_predicted"] = np.minimum(sr, 11.0)
    predict.plot_prediction(tmp_path / "q.png", [("dp", comp, summ)])
    assert not figs[0].axes[0].texts and not [ln for ln in figs[0].axes[0].lines if ln.get_marker() == "^"]
