"""File formats read from outside: mocap clips (BVH, Acclaim ASF/AMC) as skeleton frames."""
