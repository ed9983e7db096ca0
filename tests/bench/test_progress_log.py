"""bench/progress_log.py: the curve from a tqdm log with carriage returns, last update of
each logged step wins, steps without metrics are ignored."""

from bench import progress_log

LOG = (
    "train:   0%|          | 0/3000 [00:00<?, ?step/s]\r"
    "compiling the train step...\n"
    "train:   2%|▏         | 50/3000 [02:02<2:02:36,  2.49s/step, loss=3.039, loss_action=0.4298,"
    " samples_per_s=26.7, step_ms=2.39e+03]\r"
    "train:   3%|▎         | 100/3000 [02:16<1:06:46,  1.38s/step, loss=2.9, step_ms=400]\r"
    "train:   3%|▎         | 100/3000 [1:02:16<1:06:46,  1.38s/step, loss=2.553, step_ms=316]\n"
)


def test_rows_of_a_progress_bar_log():
    r = progress_log.rows(LOG)
    assert [x["step"] for x in r] == [50, 100]
    assert r[0]["loss"] == 3.039 and r[0]["step_ms"] == 2390.0 and r[0]["elapsed_s"] == 122
    assert r[1]["loss"] == 2.553 and r[1]["elapsed_s"] == 3736 and r[1]["of"] == 3000


def test_plot_and_json(tmp_path):
    log = tmp_path / "p.log"
    log.write_text(LOG)
    assert (
        progress_log.main(
            [str(log), "--plot", str(tmp_path / "l.png"), "--out", str(tmp_path / "c.json")]
        )
        == 0
    )
    assert (tmp_path / "l.png").stat().st_size > 1000 and (tmp_path / "c.json").is_file()
