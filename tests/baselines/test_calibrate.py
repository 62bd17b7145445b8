"""baselines.calibrate (``scripts/calibrate_bias.py``): bad seeds are an argparse error before torch or any episode."""

import pytest

from baselines.calibrate import main


@pytest.mark.parametrize("seeds", ["5:2", "abc", "1,1"])
def test_bad_seeds_are_refused_first(capsys, tmp_path, seeds):
    missing = tmp_path / "none.pt"
    with pytest.raises(SystemExit) as exc:
        main(["--checkpoint", str(missing), "--env", "SlamGym/MdaCircle-v0", "--seeds", seeds])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert ": error: --seeds: " in err
