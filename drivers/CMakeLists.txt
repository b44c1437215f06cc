# drivers/: hardware seams (Hokuyo SCIP 2.0, GPIO encoder, V4L2, Aravis) arrive with issue 7.
add_subdirectory(hokuyo)
