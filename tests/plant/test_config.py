"""Parameter validation, TOML loading and the documented defaults table."""
from __future__ import annotations

from pathlib import Path

import pytest

from servo_rt.cli.main import main
from servo_rt.core.ffi import ffi, lib
from servo_rt.errors import InputError
from servo_rt.plant import HdArmParams, SpongParams, TwoMassParams, load_plant
from servo_rt.plant.table import all_tables

DOCS = Path(__file__).resolve().parents[2] / "docs" / "plant.md"


def write(tmp_path, text):
    f = tmp_path / "plant.toml"
    f.write_text(text)
    return f


def test_load_hd_arm_with_overrides(tmp_path):
    f = write(tmp_path, '[plant]\nmodel = "hd_arm"\nsubsteps = 8\n[plant.params]\n'
                        'J_l = 0.1\nK1 = 5000.0\n')
    params, substeps = load_plant(f)
    assert isinstance(params, HdArmParams) and substeps == 8
    assert params.J_l == 0.1 and params.K1 == 5000.0 and params.N == 80.0


def test_unknown_key_names_file_table_and_suggestion(tmp_path):
    f = write(tmp_path, '[plant]\nmodel = "hd_arm"\n[plant.params]\nJ_link = 0.1\n')
    with pytest.raises(InputError) as exc:
        load_plant(f)
    msg = str(exc.value)
    assert msg.startswith(f"{f}: plant.params.J_link: unknown key; did you mean 'J_l'?")


@pytest.mark.parametrize("text,needle", [
    ('[plant]\nmodel = "two_mas"\n', "two_mass"),
    ('[plant]\nmodle = "spong"\n', "'model'"),
    ('[plant]\nmodel = "spong"\n[plant.params]\nk = -1.0\n', "spong.k"),
    ('[plant]\nmodel = "spong"\n[plant.params]\nk = "stiff"\n', "spong.k"),
    ('[plant]\nmodel = "hd_arm"\n[plant.params]\nT2 = 1.0\n', "hd_arm.T2"),
    ('[plant]\nmodel = "hd_arm"\nsubsteps = 0\n', "substeps"),
    ('[plant\nmodel = 1', "invalid TOML"),
    ('[drive]\n', "missing table [plant]"),
])
def test_bad_files_say_what_and_where(tmp_path, text, needle):
    f = write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_plant(f)
    assert needle in str(exc.value) and str(f) in str(exc.value)


def test_cli_reports_bad_key_and_exits_2(tmp_path, capsys):
    f = write(tmp_path, '[plant]\nmodel = "two_mass"\n[plant.params]\nJ3 = 1.0\n')
    assert main(["sim", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert "J3" in err and str(f) in err


def test_cli_sim_with_toml_and_pid(tmp_path, capsys):
    f = write(tmp_path, '[plant]\nmodel = "hd_arm"\n[plant.params]\nJ_l = 0.12\n'
                        '[pid]\nkp = 0.4\n')
    out = tmp_path / "run.npz"
    assert main(["sim", "--config", str(f), "--method", "trapezoid", "--no-ff",
                 "--out", str(out)]) == 0
    assert out.exists()
    assert "residual vibration" in capsys.readouterr().out


def test_c_init_rejects_bad_parameters():
    p = ffi.new("srt_plant *")
    prm = ffi.new("srt_two_mass_params *", {"J1": 1.0, "J2": 0.0, "b1": 0, "b2": 0, "k": 1})
    assert lib.srt_plant_init_two_mass(p, prm, 4) == lib.SRT_E_ARG
    prm.J2 = 1.0
    assert lib.srt_plant_init_two_mass(p, prm, 0) == lib.SRT_E_ARG
    assert lib.srt_plant_init_two_mass(p, prm, 1) == lib.SRT_OK
    assert lib.srt_plant_step(p, float("nan"), 0.001) == lib.SRT_E_ARG
    assert lib.srt_plant_step(p, 0.0, 0.0) == lib.SRT_E_ARG


def test_defaults_are_the_documented_rig():
    hd = HdArmParams()
    assert hd.N == 80 and hd.tau_max == 0.955
    assert 5.0 < hd.locked_mode / 6.283 < 30.0
    # the paper's trapezoid fits under the motor's peak torque
    assert (hd.J_m + hd.J_l / hd.N**2) * 20000 + hd.tc_m < hd.tau_max
    assert TwoMassParams().k == pytest.approx(hd.K1 / hd.N**2)
    assert SpongParams().two_mass().J2 == SpongParams().D


def test_docs_table_is_current():
    assert all_tables().strip() in DOCS.read_text(), \
        "docs/plant.md is stale: paste servo_rt.plant.table.all_tables()"


@pytest.mark.parametrize("text,needle", [
    ('[plant]\nmodel = "hd_arm"\nJ_link = 0.1\n', "plant.J_link: unknown key; did you mean 'J_l'?"),
    ('[plant]\nmodel = "hd_arm"\n[plant.params]\nJ_link = 0.1\n',
     "plant.params.J_link: unknown key; did you mean 'J_l'?"),
    ('[plant]\nmodel = "rigid"\nJJ = 0.1\n', "plant.JJ: unknown key; did you mean 'J'?"),
    ('[plant]\nmodel = "hd_armm"\n', "plant.model: unknown model 'hd_armm'; did you mean"),
    ('[drive]\nencoder_count = 4096\n', "drive.encoder_count: unknown key; did you mean"),
    ('[driv]\n', "driv: unknown key; did you mean 'drive'?"),
])
def test_drive_config_typos_name_the_file_and_table(tmp_path, text, needle):
    """servo-rt plant --config: the typo is named in its own table, with the file."""
    from servo_rt.drive.config import DriveConfig
    from servo_rt.drive.process import make_plant

    f = write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        make_plant(DriveConfig.load(f), str(f))
    assert str(exc.value).startswith(f"{f}: {needle}")
