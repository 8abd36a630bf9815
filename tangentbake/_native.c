/*
 * The _native extension: the method table of the compiled kernels. They live in one file per
 * stage, _tangents.c, _mikk.c, _validate.c, _fpmath.c, _raycast.c, _bakemap.c, _uvraster.c,
 * _objparse.c and _unwrap.c; _native.h lists them and the Python modules that call them, and
 * tangentbake/kernels.py chooses between each kernel and its numpy twin.
 *
 * What every kernel keeps to, so that the two give the same bits: the arithmetic is written in
 * the same order as the numpy expressions, term by term, and setup.py compiles every file
 * without floating-point contraction. Angles come from det_atan2 and det_acos (_native.h), twins
 * of tangentbake/fpmath.py's atan2 and acos (basic operations only, never libm or numpy's
 * CPU-dispatched kernels), so they too are the same bits on every machine and in both paths.
 *
 * Arrays arrive as buffers (the Python side makes them C-contiguous with the right dtype) and
 * every length is checked; an index outside its range is an error, never a read out of bounds.
 * No tuned number lives in C: the degeneracy epsilons, FLT_MIN and fpmath's atan table arrive as
 * arguments from their one definition in Python.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "_native.h"

static PyMethodDef methods[] = {
    /* _tangents.c */
    {"exact_triangles", exact_triangles, METH_VARARGS, "Per-triangle frames of the exact method for a range of triangles."},
    {"accumulate", accumulate, METH_VARARGS, "Scatter-add weighted corner tangents and weights into vertices."},
    {"project", project, METH_VARARGS, "Orthogonalize summed tangents against normals and normalize."},
    {"mikk_weld", mikk_weld, METH_VARARGS, "Welded index per vertex (bitwise-equal position, normal, UV)."},
    {"mikk_adjacency", mikk_adjacency, METH_VARARGS, "Partner of every directed edge (MikkTSpace adjacency)."},
    {"mikk_triangles", mikk_triangles, METH_VARARGS, "Per-triangle terms of MikkTSpace (degeneracy, orientation, direction)."},
    {"components", components, METH_VARARGS, "Connected components of an undirected graph (union-find)."},
    {"mikk_sums", mikk_sums, METH_VARARGS, "Per-group sums of weighted projected tangent directions (MikkTSpace)."},
    {"tangent_contract", tangent_contract, METH_VARARGS, "The output contract's tests of baked tangents (finite, unit, w)."},
    {"vector_checks", vector_checks, METH_VARARGS, "Rows of float32 normals or tangents not of unit length, w not +-1."},
    /* _mikk.c */
    {"mikk_fan_index", mikk_fan_index, METH_VARARGS, "Corners sorted by welded index (MikkTSpace's fans, tangentbake/_mikk.c)."},
    {"mikk_fan_roots", mikk_fan_roots, METH_VARARGS, "Each corner's group root in a range of fans (tangentbake/_mikk.c)."},
    {"mikk_fan_labels", mikk_fan_labels, METH_VARARGS, "Group numbers from group roots (tangentbake/_mikk.c)."},
    {"mikk_corner_weights", mikk_corner_weights, METH_VARARGS, "Projected corner angles of a range of triangles (tangentbake/_mikk.c)."},
    {"mikk_fan_frames", mikk_fan_frames, METH_VARARGS, "Group frames in a range of fans (tangentbake/_mikk.c)."},
    {"mikk_fan_vertex_frames", mikk_fan_vertex_frames, METH_VARARGS, "Each vertex's group frame in a range of fans, where no vertex is split (tangentbake/_mikk.c)."},
    /* _validate.c */
    {"green_blocks", green_blocks, METH_VARARGS, "Cross derivatives of the slopes per 2x2 block (the green check)."},
    {"green_down", green_down, METH_VARARGS, "One renormalized box-filtered mip of normal planes (the green check)."},
    {"green_codes", green_codes, METH_VARARGS, "green_blocks and green_down straight from 8-bit texel codes (the green check)."},
    {"kth_magnitude", kth_magnitude, METH_VARARGS, "The k-th smallest magnitude of the selected values (radix selection)."},
    {"green_sums", green_sums, METH_VARARGS, "Exact sums of clipped block products per tile and island (the green check)."},
    {"unit_sums", unit_sums, METH_VARARGS, "Exact sums of the unit components of a band of texels (validate step 3)."},
    {"texel_codes", texel_codes, METH_VARARGS, "Step 3's statistics of a band of 16-bit texel codes (validate step 3)."},
    {"decode_codes", decode_codes, METH_VARARGS, "Normal planes of 8-bit texel codes through per-channel tables (the green check)."},
    {"pack_codes", pack_codes, METH_VARARGS, "Integer keys of 8-bit texel codes (the validator's histogram)."},
    {"code_histogram", code_histogram, METH_VARARGS, "Distinct code keys and their texel counts (the validator's histogram)."},
    {"hypothesis_counts", hypothesis_counts, METH_VARARGS, "Step 2's decoding hypotheses over a sample of integer texel codes (validate step 2)."},
    /* _fpmath.c */
    {"atan2_array", atan2_array, METH_VARARGS, "det_atan2 over arrays (fpmath.atan2's twin)."},
    {"acos_array", acos_array, METH_VARARGS, "det_acos over arrays (fpmath.acos's twin)."},
    /* _raycast.c and _bakemap.c */
    {"raycast", raycast, METH_VARARGS, "First hits of a range of rays in a bake-map BVH (tangentbake/_raycast.c)."},
    {"raycast_partition", raycast_partition, METH_VARARGS, "The leaf order of a bake-map BVH's triangles (tangentbake/_raycast.c)."},
    {"bakemap_shade", bakemap_shade, METH_VARARGS, "The stored vectors of a range of bake-map samples (tangentbake/_bakemap.c)."},
    {"bakemap_shade_into", bakemap_shade_into, METH_VARARGS, "The same, written into the texels of the map (tangentbake/_bakemap.c)."},
    /* _uvraster.c */
    {"uvraster_texels", uvraster_texels, METH_VARARGS, "The texels of a chunk of UV raster spans (tangentbake/_uvraster.c)."},
    /* _unwrap.c */
    {"unwrap_partition", unwrap_partition, METH_VARARGS, "The unwrap's partition into parts and groups (tangentbake/_unwrap.c)."},
    {"unwrap_orders", unwrap_orders, METH_VARARGS, "The stable argsort of each row of a float64 array (tangentbake/_unwrap.c)."},
    {"unwrap_unions", unwrap_unions, METH_VARARGS, "Which unions of near-planar pieces stay near-planar (tangentbake/_unwrap.c)."},
    {"unwrap_components", unwrap_components, METH_VARARGS, "Components of triangles joined by shared edges (tangentbake/_unwrap.c)."},
    {"unwrap_local", unwrap_local, METH_VARARGS, "Each piece's vertices numbered in ascending order (tangentbake/_unwrap.c)."},
    {"unwrap_opposite", unwrap_opposite, METH_VARARGS, "Whether each half-edge has an opposite one (tangentbake/_unwrap.c)."},
    {"unwrap_classes", unwrap_classes, METH_VARARGS, "The corners of each chart's vertices (tangentbake/_unwrap.c)."},
    {"unwrap_areas", unwrap_areas, METH_VARARGS, "Each triangle's 3D and UV areas (tangentbake/_unwrap.c)."},
    /* _objparse.c */
    {"obj_count", obj_count, METH_VARARGS, "The kinds of the lines of a range of an OBJ file (tangentbake/_objparse.c)."},
    {"obj_fill", obj_fill, METH_VARARGS, "The numbers of the lines of a range of an OBJ file (tangentbake/_objparse.c)."},
    {"obj_slow", obj_slow, METH_VARARGS, "The numbers obj_fill left to Python's parser (tangentbake/_objparse.c)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_native", "Compiled kernels of tangentbake, each the twin of a numpy version.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__native(void) { return PyModule_Create(&module); }
