/*
 * _amv_fastcall: call a CasADi-generated C function from Python with a fraction of a microsecond of
 * overhead (no ctypes argument conversion, no buffer copies).
 *
 * Hand-written and model-independent; compiled at run time by amv_codegen.runtime.compiled.fastcall_module()
 * against this interpreter's and numpy's headers.
 *
 *   k = Kernel(address, in_sizes, out_shapes, sz_arg, sz_res, sz_iw, sz_w)
 *   k(in_0, ..., in_{m-1})            -> new output array (one output) or tuple of arrays, or None
 *   k.run(in_0, ..., out_0, ...)      -> 0, or 1 + index of the first argument that does not qualify
 *
 * address is the C function `int f(const double** arg, double** res, casadi_int* iw, double* w, int mem)`
 * (from ctypes).  An input qualifies when it is a numpy float64 array (native byte order), C- or
 * F-contiguous, of exactly in_sizes[i] elements, with ndim 1 or ndim 2 and one dimension 1 (the shapes
 * amv_codegen.runtime.model._vec accepts without copying).  Otherwise k(...) returns None / run returns the
 * index, nothing is written, and the Python caller converts and retries or raises its ValueError.
 * Outputs are float64 arrays of out_shapes[j] in Fortran order (CasADi's column-major dense layout);
 * run requires writable F-contiguous float64 arrays of the right size.  A non-zero status of the C
 * function raises RuntimeError.
 *
 * Memory: the work vectors iw and w belong to the Kernel object.  Calls hold the GIL throughout, so two
 * threads never use them at once; the generated function itself keeps no state (mem = 0; its
 * checkout/release are no-ops for SX functions).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <stdint.h>

#define MAX_ARGS 16

typedef int (*casadi_fn)(const double** arg, double** res, void* iw, double* w, int mem);

typedef struct {
    PyObject_HEAD
    casadi_fn fn;
    int n_in, n_out;
    npy_intp in_size[MAX_ARGS];
    npy_intp out_size[MAX_ARGS];
    int out_nd[MAX_ARGS];
    npy_intp out_dims[MAX_ARGS][2];
    const double** arg;
    double** res;
    void* iw;
    double* w;
} Kernel;

static void Kernel_dealloc(Kernel* self)
{
    PyMem_Free((void*)self->arg);
    PyMem_Free(self->res);
    PyMem_Free(self->iw);
    PyMem_Free(self->w);
    Py_TYPE(self)->tp_free((PyObject*)self);
}

static int Kernel_init(Kernel* self, PyObject* args, PyObject* kwds)
{
    unsigned long long addr;
    PyObject *ins, *outs, *fast;
    Py_ssize_t sz_arg, sz_res, sz_iw, sz_w, i;
    (void)kwds;
    /* A second __init__ (or one after a failed first) starts from nothing: the object is unusable
     * (fn == NULL, every call refused) until this one succeeds. */
    self->fn = NULL;
    PyMem_Free((void*)self->arg);
    PyMem_Free(self->res);
    PyMem_Free(self->iw);
    PyMem_Free(self->w);
    self->arg = NULL;
    self->res = NULL;
    self->iw = NULL;
    self->w = NULL;
    self->n_in = self->n_out = 0;
    if (!PyArg_ParseTuple(args, "KOOnnnn", &addr, &ins, &outs, &sz_arg, &sz_res, &sz_iw, &sz_w)) return -1;
    if (!addr) {
        PyErr_SetString(PyExc_ValueError, "null function address");
        return -1;
    }
    if (sz_arg < 0 || sz_res < 0 || sz_iw < 0 || sz_w < 0) {
        PyErr_SetString(PyExc_ValueError, "work sizes must be >= 0");
        return -1;
    }
    fast = PySequence_Fast(ins, "in_sizes must be a sequence");
    if (!fast) return -1;
    if (PySequence_Fast_GET_SIZE(fast) > MAX_ARGS) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "too many inputs");
        return -1;
    }
    self->n_in = (int)PySequence_Fast_GET_SIZE(fast);
    for (i = 0; i < self->n_in; ++i) {
        self->in_size[i] = PyLong_AsSsize_t(PySequence_Fast_GET_ITEM(fast, i));
    }
    Py_DECREF(fast);
    if (PyErr_Occurred()) return -1;
    for (i = 0; i < self->n_in; ++i) {
        if (self->in_size[i] < 0) {
            PyErr_SetString(PyExc_ValueError, "input sizes must be >= 0");
            return -1;
        }
    }
    fast = PySequence_Fast(outs, "out_shapes must be a sequence");
    if (!fast) return -1;
    if (PySequence_Fast_GET_SIZE(fast) > MAX_ARGS) {
        Py_DECREF(fast);
        PyErr_SetString(PyExc_ValueError, "too many outputs");
        return -1;
    }
    self->n_out = (int)PySequence_Fast_GET_SIZE(fast);
    for (i = 0; i < self->n_out; ++i) {
        PyObject* shp = PySequence_Fast(PySequence_Fast_GET_ITEM(fast, i), "an output shape must be a sequence");
        Py_ssize_t nd, j;
        if (!shp) {
            Py_DECREF(fast);
            return -1;
        }
        nd = PySequence_Fast_GET_SIZE(shp);
        if (nd < 1 || nd > 2) {
            Py_DECREF(shp);
            Py_DECREF(fast);
            PyErr_SetString(PyExc_ValueError, "output shapes must have 1 or 2 dimensions");
            return -1;
        }
        self->out_nd[i] = (int)nd;
        self->out_size[i] = 1;
        for (j = 0; j < nd; ++j) {
            self->out_dims[i][j] = PyLong_AsSsize_t(PySequence_Fast_GET_ITEM(shp, j));
            if (self->out_dims[i][j] < 0 && !PyErr_Occurred()) {
                PyErr_SetString(PyExc_ValueError, "output dimensions must be >= 0");
            }
            self->out_size[i] *= self->out_dims[i][j];
        }
        Py_DECREF(shp);
    }
    Py_DECREF(fast);
    if (PyErr_Occurred()) return -1;
    if (sz_arg < self->n_in) sz_arg = self->n_in;
    if (sz_res < self->n_out) sz_res = self->n_out;
    self->arg = (const double**)PyMem_Calloc((size_t)sz_arg + 1, sizeof(double*));
    self->res = (double**)PyMem_Calloc((size_t)sz_res + 1, sizeof(double*));
    self->iw = PyMem_Calloc((size_t)sz_iw + 1, sizeof(long long));
    self->w = (double*)PyMem_Calloc((size_t)sz_w + 1, sizeof(double));
    if (!self->arg || !self->res || !self->iw || !self->w) {
        PyErr_NoMemory();
        return -1;
    }
    self->fn = (casadi_fn)(uintptr_t)addr; /* last: a Kernel is callable only when fully set up */
    return 0;
}

/* 1 if x is a usable input of n doubles, else 0. */
static int input_ok(PyObject* x, npy_intp n)
{
    PyArrayObject* a;
    int nd;
    if (!PyArray_Check(x)) return 0;
    a = (PyArrayObject*)x;
    if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_ISNOTSWAPPED(a) || PyArray_SIZE(a) != n) return 0;
    if (!(PyArray_FLAGS(a) & (NPY_ARRAY_C_CONTIGUOUS | NPY_ARRAY_F_CONTIGUOUS))) return 0;
    nd = PyArray_NDIM(a);
    if (nd == 1) return 1;
    return nd == 2 && (PyArray_DIM(a, 0) == 1 || PyArray_DIM(a, 1) == 1);
}

static int output_ok(PyObject* x, npy_intp n)
{
    PyArrayObject* a;
    if (!PyArray_Check(x)) return 0;
    a = (PyArrayObject*)x;
    return PyArray_TYPE(a) == NPY_DOUBLE && PyArray_ISNOTSWAPPED(a) && PyArray_SIZE(a) == n &&
           (PyArray_FLAGS(a) & NPY_ARRAY_F_CONTIGUOUS) && (PyArray_FLAGS(a) & NPY_ARRAY_WRITEABLE);
}

static PyObject* Kernel_call(Kernel* self, PyObject* args, PyObject* kwds)
{
    PyObject* outs[MAX_ARGS];
    Py_ssize_t nargs = PyTuple_GET_SIZE(args);
    int i, rc;
    if (!self->fn) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is not initialised (created without a successful __init__)");
        return NULL;
    }
    if (kwds && PyDict_GET_SIZE(kwds)) {
        PyErr_SetString(PyExc_TypeError, "no keyword arguments");
        return NULL;
    }
    if (nargs != self->n_in) {
        PyErr_Format(PyExc_TypeError, "takes %d inputs, got %zd", self->n_in, nargs);
        return NULL;
    }
    for (i = 0; i < self->n_in; ++i) {
        PyObject* x = PyTuple_GET_ITEM(args, i);
        if (!input_ok(x, self->in_size[i])) Py_RETURN_NONE;
        self->arg[i] = (const double*)PyArray_DATA((PyArrayObject*)x);
    }
    for (i = 0; i < self->n_out; ++i) {
        outs[i] = PyArray_EMPTY(self->out_nd[i], self->out_dims[i], NPY_DOUBLE, 1);
        if (!outs[i]) {
            while (i--) Py_DECREF(outs[i]);
            return NULL;
        }
        self->res[i] = (double*)PyArray_DATA((PyArrayObject*)outs[i]);
    }
    rc = self->fn(self->arg, self->res, self->iw, self->w, 0);
    if (rc) {
        for (i = 0; i < self->n_out; ++i) Py_DECREF(outs[i]);
        PyErr_Format(PyExc_RuntimeError, "the generated function returned %d", rc);
        return NULL;
    }
    if (self->n_out == 1) return outs[0];
    {
        PyObject* t = PyTuple_New(self->n_out);
        if (!t) {
            for (i = 0; i < self->n_out; ++i) Py_DECREF(outs[i]);
            return NULL;
        }
        for (i = 0; i < self->n_out; ++i) PyTuple_SET_ITEM(t, i, outs[i]);
        return t;
    }
}

static PyObject* Kernel_run(Kernel* self, PyObject* const* args, Py_ssize_t nargs)
{
    int i, rc;
    const int n_in = self->n_in, total = self->n_in + self->n_out;
    if (!self->fn) {
        PyErr_SetString(PyExc_RuntimeError, "Kernel is not initialised (created without a successful __init__)");
        return NULL;
    }
    if (nargs != total) {
        PyErr_Format(PyExc_TypeError, "run() takes %d arguments (%d inputs, %d outputs), got %zd", total, n_in,
                     self->n_out, nargs);
        return NULL;
    }
    for (i = 0; i < n_in; ++i) {
        if (!input_ok(args[i], self->in_size[i])) return PyLong_FromLong(i + 1);
    }
    for (i = n_in; i < total; ++i) {
        if (!output_ok(args[i], self->out_size[i - n_in])) return PyLong_FromLong(i + 1);
    }
    for (i = 0; i < n_in; ++i) self->arg[i] = (const double*)PyArray_DATA((PyArrayObject*)args[i]);
    for (i = n_in; i < total; ++i) self->res[i - n_in] = (double*)PyArray_DATA((PyArrayObject*)args[i]);
    rc = self->fn(self->arg, self->res, self->iw, self->w, 0);
    if (rc) {
        PyErr_Format(PyExc_RuntimeError, "the generated function returned %d", rc);
        return NULL;
    }
    return PyLong_FromLong(0);
}

static PyMethodDef Kernel_methods[] = {
    {"run", (PyCFunction)(void (*)(void))Kernel_run, METH_FASTCALL,
     "run(*inputs, *outputs) -> 0 (outputs filled in place), or 1 + index of the first unusable argument"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject KernelType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "_amv_fastcall.Kernel",
    .tp_basicsize = sizeof(Kernel),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One CasADi-generated C function bound to preallocated work vectors.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Kernel_init,
    .tp_dealloc = (destructor)Kernel_dealloc,
    .tp_call = (ternaryfunc)Kernel_call,
    .tp_methods = Kernel_methods,
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "_amv_fastcall", "Direct calls of CasADi-generated C functions.", -1, NULL,
};

PyMODINIT_FUNC PyInit__amv_fastcall(void)
{
    PyObject* m;
    import_array();
    if (PyType_Ready(&KernelType) < 0) return NULL;
    m = PyModule_Create(&moduledef);
    if (!m) return NULL;
    Py_INCREF(&KernelType);
    if (PyModule_AddObject(m, "Kernel", (PyObject*)&KernelType) < 0) {
        Py_DECREF(&KernelType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
