"""``python -m pinkp.mocap {bvh,mvnx}``: import recordings (:mod:`pinkp.mocap.importer`)."""

from pinkp.mocap.importer import main

raise SystemExit(main())
