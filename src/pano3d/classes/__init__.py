"""Class sets (ScanNet20, ScanNet200, ScanNet++, NYU40, procedural) and user class files."""

from pano3d.classes.class_set import BUILTIN_NAMES, ClassSet, load_class_file, load_class_set

__all__ = ["BUILTIN_NAMES", "ClassSet", "load_class_file", "load_class_set"]
