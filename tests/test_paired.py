"""a3c.tools.paired: the per-episode difference of two evaluations, by hand."""

import json

import pytest

from a3c.tools.paired import PairingError, main, paired


def evaluation(returns, seed=1_000_000):
    return {"seed": seed, "returns": returns}


def test_the_mean_and_standard_error_of_the_differences():
    # differences 2, 0, 5: mean 7/3; squared deviations 1/9 + 49/9 + 64/9 = 114/9, over n - 1 = 2 gives 19/3,
    # so stdev sqrt(19/3) = 2.5166 and the standard error 2.5166 / sqrt(3) = 1.4530
    r = paired(evaluation([10.0, 20.0, 30.0]), evaluation([8.0, 20.0, 25.0]))
    assert r["difference"] == pytest.approx(7 / 3)
    assert r["standard_error"] == pytest.approx(1.4530, abs=1e-4)
    assert r["mean_a"] == pytest.approx(20.0) and r["mean_b"] == pytest.approx(53 / 3)
    assert (r["a_better"], r["b_better"]) == (2, 0)  # the tie on the second seed counts for neither


def test_pairing_shrinks_the_error_where_the_tracks_set_the_score():
    # B is A less 3 on every track: the returns spread by 400, the differences not at all
    r = paired(evaluation([100.0, 500.0, 900.0]), evaluation([97.0, 497.0, 897.0]))
    assert r["difference"] == pytest.approx(3.0)
    assert r["standard_error"] == pytest.approx(0.0, abs=1e-9)
    assert r["z"] == float("inf")


@pytest.mark.parametrize(
    "a, b",
    [
        (evaluation([1.0, 2.0]), evaluation([1.0, 2.0], seed=5)),  # other tracks
        (evaluation([1.0, 2.0]), evaluation([1.0, 2.0, 3.0])),  # other episode counts
        (evaluation([1.0]), evaluation([2.0])),  # no spread to estimate
    ],
)
def test_evaluations_that_do_not_pair_are_refused(a, b):
    with pytest.raises(PairingError):
        paired(a, b)


def test_the_command_line_refuses_in_one_line_and_keeps_an_existing_output(tmp_path, capsys):
    a, b, other, out = (tmp_path / n for n in ("a.json", "b.json", "other.json", "out.json"))
    a.write_text(json.dumps(evaluation([10.0, 20.0, 30.0])))
    b.write_text(json.dumps(evaluation([8.0, 20.0, 25.0])))
    other.write_text(json.dumps(evaluation([8.0, 20.0, 25.0], seed=7)))
    with pytest.raises(SystemExit) as e:
        main([str(a), str(other)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "different seeds" in err

    assert main([str(a), str(b), "--json", str(out)]) == 0
    assert "+2.3 ± 1.5" in capsys.readouterr().out
    written = out.read_text()
    with pytest.raises(SystemExit) as e:
        main([str(a), str(b), "--json", str(out)])
    assert e.value.code == 2 and out.read_text() == written


def test_several_a_files_are_averaged_per_seed_first(tmp_path, capsys):
    # A1 - B = 4, -2, 1 and A2 - B = 0, 2, 1: the mean of A1 and A2 is B + (2, 0, 1), so the difference is 1
    # and its standard error stdev(2, 0, 1) / sqrt(3) = 1 / sqrt(3) = 0.577
    files = {
        "a1": evaluation([14.0, 18.0, 31.0]),
        "a2": evaluation([10.0, 22.0, 31.0]),
        "b": evaluation([10.0, 20.0, 30.0]),
        "other": evaluation([10.0, 20.0, 30.0], seed=9),
    }
    for name, data in files.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(data))
    a1, a2, b, other = (str(tmp_path / f"{n}.json") for n in files)
    assert main([a1, a2, b]) == 0
    assert "+1.0 ± 0.6" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main([a1, other, b])
    assert e.value.code == 2 and "A evaluations played different seeds" in capsys.readouterr().err
