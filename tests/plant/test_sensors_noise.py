"""The sensors draw their noise as ``random.Random(seed).gauss`` does, to the last bit: the
sensor models carry their own copy of it (compiled with the plant, ``setup.py``), and a seed
must keep meaning the same landing."""

from __future__ import annotations

import random

from plant_emulator.plant import Plant
from plant_emulator.scenario import load_scenario
from plant_emulator.sensors import Sensors


def test_sensor_noise_is_the_standard_library_gauss_draw_for_draw() -> None:
    scenario = load_scenario("dry")
    sensors = Sensors(scenario.plant.sensors, Plant(scenario.plant), seed=7)
    reference = random.Random(7)
    sigmas = [0.0, 0.05, 1.0, 20.0, 1e-3]
    for k in range(10_001):  # odd: the last draw leaves a spare normal behind in both
        sigma = sigmas[k % len(sigmas)]
        assert sensors._gauss(0.5, sigma) == reference.gauss(0.5, sigma), k
    # Both generators are in the same state after the same draws.
    assert sensors.rng.random() == reference.random()
