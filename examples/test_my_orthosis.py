"""HIL tests as a user writes them: only the `hil` fixture of the orthosis-hil plugin.

    python -m pytest examples/test_my_orthosis.py               # native firmware
    python -m pytest examples/ --hil-link serial:///dev/ttyACM0?baud=921600   # a board
"""


def test_the_default_therapy_tracks(hil):
    result = hil.run("lateral_bending", duration=6.0)
    result.assert_rmse(max_deg=1.0)
    assert result.metrics["firmware_exit"] == 0


def test_an_open_potentiometer_is_caught_within_5_ms(hil):
    result = hil.run("lateral_bending", duration=3.0, faults=[hil.fault("pot1:open@2s")])
    reaction_ms = result.assert_reaction(after="fault 0", expect="fw_state == SAFE", within="5ms")
    assert reaction_ms <= 5.0
    result.assert_max("|duty1|", below=1e-4, window="2.01s-3s")


def test_the_impedance_controller_yields_to_a_resisting_patient(hil):
    result = hil.run("lateral_bending", duration=8.0, controller="ASMC",
                     patient=hil.patient(stiffness=100.0, start=1.5, rise=1.0, hold=4.0),
                     params={"INTERACTION_LIMIT_NM": 100.0})
    result.assert_max("|tau_ext1|", below=0.25)
    assert result.signal("w").min() < 0.05  # the patient took charge
