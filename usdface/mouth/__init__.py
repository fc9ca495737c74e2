"""The mouth: dental arches, gums, tongue and the oral cavity behind the lips (:mod:`usdface.mouth.model`), and
the stage that writes them (:mod:`usdface.mouth.stage`)."""
