"""The example session files and rig files (sessions/*.toml, rigs/*.toml, tension_sweep.py), installed as
``labstand.examples`` so that a wheel carries them: ``labstand init DIR`` copies them into a lab folder.
This file only makes the folder a package; it is not copied."""
