import csv
import io
import json
import math

import pytest
from conftest import need_shared

from appliance.cli import main
from appliance.evaluation.metrics import COLUMNS, evaluate
from appliance.evaluation.mot import EvalInputError, load_mot

# The reference table of ../shared/eval-reference/README.md (py-motmetrics and TrackEval agree on it).
REFERENCE = {
    "TUD-Campus": dict(
        IDF1=55.7659,
        IDP=72.9730,
        IDR=45.1253,
        Rcll=58.2173,
        Prcn=94.1441,
        GT=8,
        MT=1,
        PT=6,
        ML=1,
        FP=13,
        FN=150,
        IDSW=7,
        FM=7,
        MOTA=52.6462,
        MOTP=(1 - 0.277201) * 100,
        HOTA=39.14,
    ),
    "TUD-Stadtmitte": dict(
        IDF1=64.4619,
        IDP=81.9760,
        IDR=53.1142,
        Rcll=60.8997,
        Prcn=93.9920,
        GT=10,
        MT=5,
        PT=4,
        ML=1,
        FP=45,
        FN=452,
        IDSW=7,
        FM=6,
        MOTA=56.4014,
        MOTP=(1 - 0.345904) * 100,
        HOTA=39.78,
    ),
    "Total": dict(
        IDF1=62.4296,
        IDP=79.9176,
        IDR=51.2211,
        Rcll=60.2640,
        Prcn=94.0268,
        GT=18,
        MT=6,
        PT=10,
        ML=2,
        FP=58,
        FN=602,
        IDSW=14,
        FM=13,
        MOTA=55.5116,
        MOTP=(1 - 0.330177) * 100,
        HOTA=40.00,
    ),
}


@pytest.fixture
def tud():
    base = need_shared("eval-reference")
    return [(n, base / n / "gt.txt", base / n / "test.txt") for n in ("TUD-Campus", "TUD-Stadtmitte")]


def test_tud_reference_values(tud):
    rows = evaluate(tud)
    for seq, ref in REFERENCE.items():
        for col, want in ref.items():
            tol = 0.006 if col == "HOTA" else 1e-3
            assert rows[seq][col] == pytest.approx(want, abs=tol), f"{seq} {col}"


def write(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def toy(tmp_path):
    """One person on the seam of a 100 px wide frame, four frames.

    frame 1: tracked as id 7, written as x = -5 (the same box as x = 95 on the cylinder)
    frame 2: id 7 again;  frame 3: id 8 (an ID switch);  frame 4: missed, and a false positive elsewhere.
    """
    gt = write(tmp_path / "gt.txt", [f"{f},1,95,0,10,10,1,-1,-1,-1" for f in (1, 2, 3, 4)])
    res = write(
        tmp_path / "res.txt",
        ["1,7,-5,0,10,10,1,-1,-1,-1", "2,7,95,0,10,10,1,-1,-1,-1", "3,8,95,0,10,10,1,-1,-1,-1", "4,9,50,0,10,10,1,-1,-1,-1"],
    )
    return gt, res


def test_toy_case_by_hand_on_the_cylinder(toy):
    row = evaluate([("toy", *toy)], width=100)["toy"]
    # TP 3, FN 1, FP 1, IDSW 1 over 4 ground-truth boxes
    assert (row["FP"], row["FN"], row["IDSW"], row["GT"], row["PT"], row["FM"]) == (1, 1, 1, 1, 1, 0)
    assert row["MOTA"] == pytest.approx(100 * (1 - 3 / 4))
    assert row["MOTAL"] == pytest.approx(100 * (1 - (2 + math.log10(2)) / 4))
    assert row["MOTP"] == pytest.approx(100.0)
    assert row["Rcll"] == pytest.approx(75.0) and row["Prcn"] == pytest.approx(75.0)
    assert row["FAR"] == pytest.approx(0.25)
    # identity: gt 1 <-> id 7 shares 2 of 4 boxes on each side
    assert row["IDF1"] == pytest.approx(50.0) and row["IDP"] == pytest.approx(50.0) and row["IDR"] == pytest.approx(50.0)


def test_toy_case_plain_does_not_wrap(toy):
    row = evaluate([("toy", *toy)])["toy"]
    assert (row["FP"], row["FN"]) == (2, 2)  # x = -5 no longer matches x = 95
    assert row["MOTA"] == pytest.approx(100 * (1 - 5 / 4))


def test_cli_json_and_csv(toy, capsys):
    gt, res = toy
    assert main(["eval", "--gt", str(gt), "--res", str(res), "--name", "toy", "--width", "100", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"toy", "Total"}
    assert list(out["toy"]) == COLUMNS
    assert out["Total"]["MOTA"] == pytest.approx(25.0)
    assert main(["eval", "--gt", str(gt), "--res", str(res), "--gt", str(gt), "--res", str(res), "--width", "100", "--csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    folder = gt.parent.name  # the default name of a gt.txt is its folder's
    assert [r["sequence"] for r in rows] == [folder, f"{folder}-2", "Total"]
    assert int(rows[-1]["IDSW"]) == 2 and float(rows[-1]["MOTA"]) == pytest.approx(25.0)


def test_cli_table_and_seqmap(toy, tmp_path, capsys):
    gt, res = toy
    seqmap = write(tmp_path / "seqs.txt", ["# name,gt,res", f"a,{gt.name},{res.name}"])
    assert main(["eval", "--seqmap", str(seqmap), "--width", "100"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["Name"] + COLUMNS
    assert lines[1].split()[0] == "a" and lines[2].split()[0] == "Total"


@pytest.mark.parametrize(
    "line,words",
    [
        ("1,1,10,10", "at least 6"),
        ("1,1,10,abc,5,5", "not a number"),
        ("0,1,10,10,5,5", "frame must be"),
        ("1,-1,10,10,5,5", "id must be"),
        ("1,1,10,10,0,5", "must be positive"),
        ("1,1,10,10,nan,5", "finite"),
    ],
)
def test_malformed_lines_name_the_line(tmp_path, line, words):
    p = write(tmp_path / "bad.txt", ["1,2,10,10,5,5,1", "# a comment", line])
    with pytest.raises(EvalInputError) as exc:
        load_mot(p, is_gt=False)
    assert f"{p}:3:" in str(exc.value) and words in str(exc.value)


def test_duplicate_id_in_a_frame(tmp_path):
    p = write(tmp_path / "dup.txt", ["1,2,10,10,5,5", "1,3,10,10,5,5", "1,2,20,10,5,5"])
    with pytest.raises(EvalInputError, match=r"dup.txt:3: the same id"):
        load_mot(p, is_gt=True)


def test_cli_malformed_file_exits_2(tmp_path, capsys):
    gt = write(tmp_path / "gt.txt", ["1,1,10,10,5,5,1"])
    res = write(tmp_path / "res.txt", ["1,1,10,10,5"])
    assert main(["eval", "--gt", str(gt), "--res", str(res)]) == 2
    assert "res.txt:1:" in capsys.readouterr().err


def test_zero_marked_gt_is_ignored(tmp_path):
    gt = write(tmp_path / "gt.txt", ["1,1,10,10,5,5,1", "1,2,50,10,5,5,0"])
    res = write(tmp_path / "res.txt", ["1,1,10,10,5,5,1"])
    row = evaluate([("s", gt, res)])["s"]
    assert (row["FN"], row["FP"], row["GT"]) == (0, 0, 1)
