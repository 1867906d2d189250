"""Geometry helpers, the one home of cameras, depth and SE(3) code: pinhole cameras from
pointmaps (`cameras`, torch), rigid transforms and depth -> points (`transforms`, torch), resizing,
intrinsics scaling and depth lifting on arrays (`arrays`, numpy) and point-set alignment
(`alignment`)."""
