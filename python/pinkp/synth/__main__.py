"""``python -m pinkp.synth``: generate a synthetic dataset (:mod:`pinkp.synth.generate`)."""

from pinkp.synth.generate import main

raise SystemExit(main())
