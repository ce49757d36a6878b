/* The argument check of the ahead-of-time flight kernels (wavehil.shared.kernels, wavehil compile).
 *
 * numba.pycc's exported functions do not check their arguments' types: an array of another
 * dimension or dtype would be read as the exported one.  numba's dispatcher checks them in C
 * before every call; this module does the same for the extension, so a kernel call costs what it
 * cost under the JIT.  Built by `wavehil compile` next to the kernels' extension; the module name
 * is given at build time (-DWAVEHIL_ARGCHECK_NAME=...).
 *
 * matches(spec, args) -> bool: args (a tuple) has len(spec) items and item k is
 *   - spec[k] a type (float, int, bool, numpy.float64): exactly of that type (an int must fit
 *     in int64, numba's type of a Python int);
 *   - spec[k] a tuple (type_num, ndim, flags mask, flags wanted): an exact numpy.ndarray of that
 *     dtype number in native byte order, that many dimensions, and (flags & mask) == wanted.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#define STR2(x) #x
#define STR(x) STR2(x)
#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)

static int matches_one(PyObject *want, PyObject *arg)
{
    if (PyType_Check(want)) {
        if ((PyObject *)Py_TYPE(arg) != want)
            return 0;
        if (want == (PyObject *)&PyLong_Type) {
            int overflow = 0;
            PyLong_AsLongLongAndOverflow(arg, &overflow);
            if (PyErr_Occurred()) {
                PyErr_Clear();
                return 0;
            }
            return overflow == 0;
        }
        return 1;
    }
    if (!PyTuple_CheckExact(want) || PyTuple_GET_SIZE(want) != 4 || !PyArray_CheckExact(arg))
        return 0;
    PyArrayObject *a = (PyArrayObject *)arg;
    long type_num = PyLong_AsLong(PyTuple_GET_ITEM(want, 0));
    long ndim = PyLong_AsLong(PyTuple_GET_ITEM(want, 1));
    long mask = PyLong_AsLong(PyTuple_GET_ITEM(want, 2));
    long flags = PyLong_AsLong(PyTuple_GET_ITEM(want, 3));
    if (PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    return PyArray_DESCR(a)->type_num == type_num && PyArray_ISNOTSWAPPED(a) && PyArray_NDIM(a) == ndim &&
           (PyArray_FLAGS(a) & mask) == flags;
}

static PyObject *matches(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    if (nargs != 2 || !PyTuple_CheckExact(args[0]) || !PyTuple_CheckExact(args[1])) {
        PyErr_SetString(PyExc_TypeError, "matches(spec: tuple, args: tuple)");
        return NULL;
    }
    PyObject *spec = args[0], *values = args[1];
    Py_ssize_t n = PyTuple_GET_SIZE(spec);
    if (PyTuple_GET_SIZE(values) != n)
        Py_RETURN_FALSE;
    for (Py_ssize_t k = 0; k < n; k++) {
        if (!matches_one(PyTuple_GET_ITEM(spec, k), PyTuple_GET_ITEM(values, k)))
            Py_RETURN_FALSE;
    }
    Py_RETURN_TRUE;
}

static PyMethodDef methods[] = {
    {"matches", (PyCFunction)(void (*)(void))matches, METH_FASTCALL, "matches(spec, args) -> bool"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, STR(WAVEHIL_ARGCHECK_NAME), NULL, -1, methods};

PyMODINIT_FUNC CAT(PyInit_, WAVEHIL_ARGCHECK_NAME)(void)
{
    import_array();
    return PyModule_Create(&module);
}
