// The one source of the precompiled-header donors (cmake/RivermapPch.cmake):
// each donor compiles its header set once, and every project target of its
// kind reuses it. Nothing links the library donor; the program donor does
// nothing.
int main() { return 0; }
