// The per-slot TraCI calls of cosim.batch.shared_roads.SharedRoads, in one C++ loop per SUMO step.
//
// A lead-vehicle batch runs ~100 scenarios side by side in one SUMO (cosim/batch/shared_roads.py).
// Every SUMO step, every slot needs three libsumo calls: the ego mirrored (moveTo, setSpeed),
// the lead commanded (setSpeed, when its command changes), and the ego's leader read back
// (getLeader). Made one by one from Python, through libsumo's SWIG wrappers, those calls and
// the loops around them cost more than SUMO's step itself. This module makes the same calls,
// in the same order and with the same arguments, from C++: the same libsumo functions
// (libsumo::Vehicle::moveTo, ...) of the libsumo Python module already loaded in this
// process, found with dlsym, so they act on its simulation. Nothing is computed here that
// the Python loop does not compute; multiroad.py keeps that loop as the fallback when this
// module is not built or the loaded libsumo lacks one of the functions, and a test checks
// that both give the same outcomes, bit for bit.
//
// State: one table of slots (the ego's and the lead's vehicle ids, the lane, the ego's
// current leader id), bound by bind(); libsumo runs one simulation per process, so one
// table per process is all SharedRoads needs.
//
// Arrays are passed as writable buffers (numpy arrays, C-contiguous) of the slot count K:
// float64 for positions and speeds, bool (uint8) for masks, int64 for counters.
//
// Built by setup.py at install; after editing this file, build it again (pip install -e .).

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <dlfcn.h>

#include <exception>
#include <string>
#include <utility>
#include <vector>

namespace {

// The libsumo functions used, with their signatures in sumo/include/libsumo/Vehicle.h, and their
// mangled names (g++'s Itanium ABI, std::string of the C++11 ABI), as the libsumo 1.28 wheel exports
// them (nm -D). A libsumo that lacks one of them (another signature, another ABI) makes load()
// return False, and SharedRoads uses its Python loops.
using MoveTo = void (*)(const std::string&, const std::string&, double, int);
using SetSpeed = void (*)(const std::string&, double);
using GetLeader = std::pair<std::string, double> (*)(const std::string&, double);
using GetDouble = double (*)(const std::string&);

const char* const MOVE_TO = "_ZN7libsumo7Vehicle6moveToERKNSt7__cxx1112basic_stringIcSt11char_traitsIcESaIcEEES8_di";
const char* const SET_SPEED = "_ZN7libsumo7Vehicle8setSpeedERKNSt7__cxx1112basic_stringIcSt11char_traitsIcESaIcEEEd";
const char* const GET_LEADER = "_ZN7libsumo7Vehicle9getLeaderERKNSt7__cxx1112basic_stringIcSt11char_traitsIcESaIcEEEd";
const char* const GET_SPEED = "_ZN7libsumo7Vehicle8getSpeedERKNSt7__cxx1112basic_stringIcSt11char_traitsIcESaIcEEE";
const char* const GET_ACCEL = "_ZN7libsumo7Vehicle15getAccelerationERKNSt7__cxx1112basic_stringIcSt11char_traitsIcESaIcEEE";

MoveTo move_to = nullptr;
SetSpeed set_speed = nullptr;
GetLeader get_leader = nullptr;
GetDouble get_speed = nullptr;
GetDouble get_accel = nullptr;

struct Slot {
    std::string ego, lead, lane;
    std::string lead_now;   // the ego's leader after the last step ("" for none)
};
std::vector<Slot> slots;

// A writable buffer of exactly n items of the given size, or a Python error.
bool get_buffer(PyObject* obj, Py_buffer* view, Py_ssize_t n, Py_ssize_t itemsize, const char* name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) != 0) return false;
    if (view->itemsize != itemsize || view->len != n * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items of %zd bytes", name, n, itemsize);
        PyBuffer_Release(view);
        return false;
    }
    return true;
}

// The buffers of one call, released on scope exit. After a failed take every later take returns
// nullptr too (the Python error of the first stays set), so a call takes all it needs, then checks failed.
struct Buffers {
    std::vector<Py_buffer> views;
    bool failed = false;
    explicit Buffers(size_t n) { views.reserve(n); }   // no reallocation: the views stay where they are
    ~Buffers() { for (Py_buffer& v : views) PyBuffer_Release(&v); }
    template <typename T>
    T* take(PyObject* obj, Py_ssize_t n, const char* name) {
        if (failed) return nullptr;
        views.emplace_back();
        if (!get_buffer(obj, &views.back(), n, sizeof(T), name)) {
            views.pop_back();
            failed = true;
            return nullptr;
        }
        return static_cast<T*>(views.back().buf);
    }
};

PyObject* sumo_error(const char* where, const std::string& vid, const char* what) {
    PyErr_Format(PyExc_RuntimeError, "libsumo %s(%s): %s", where, vid.c_str(), what);
    return nullptr;
}

// load(path): resolve the libsumo functions in the already loaded module at path. True if all were found.
PyObject* load(PyObject*, PyObject* args) {
    const char* path;
    if (!PyArg_ParseTuple(args, "s", &path)) return nullptr;
    void* lib = dlopen(path, RTLD_NOW | RTLD_NOLOAD);
    if (lib == nullptr) Py_RETURN_FALSE;
    move_to = reinterpret_cast<MoveTo>(dlsym(lib, MOVE_TO));
    set_speed = reinterpret_cast<SetSpeed>(dlsym(lib, SET_SPEED));
    get_leader = reinterpret_cast<GetLeader>(dlsym(lib, GET_LEADER));
    get_speed = reinterpret_cast<GetDouble>(dlsym(lib, GET_SPEED));
    get_accel = reinterpret_cast<GetDouble>(dlsym(lib, GET_ACCEL));
    dlclose(lib);   // the Python module keeps it loaded
    if (move_to && set_speed && get_leader && get_speed && get_accel) Py_RETURN_TRUE;
    Py_RETURN_FALSE;
}

// resize(K): K empty slots.
PyObject* resize(PyObject*, PyObject* args) {
    Py_ssize_t k;
    if (!PyArg_ParseTuple(args, "n", &k)) return nullptr;
    slots.assign(static_cast<size_t>(k), Slot{});
    Py_RETURN_NONE;
}

// bind(j, ego_id, lead_id, lane_id): slot j holds these vehicles from now on; no leader yet.
PyObject* bind(PyObject*, PyObject* args) {
    Py_ssize_t j;
    const char *ego, *lead, *lane;
    if (!PyArg_ParseTuple(args, "nsss", &j, &ego, &lead, &lane)) return nullptr;
    if (j < 0 || static_cast<size_t>(j) >= slots.size()) {
        PyErr_Format(PyExc_IndexError, "slot %zd of %zu", j, slots.size());
        return nullptr;
    }
    slots[j] = Slot{ego, lead, lane, ""};
    Py_RETURN_NONE;
}

// mirror(mirror, cmd_pos, v_new, changed, lead_next): for each slot j with mirror[j], in slot order,
//   moveTo(ego, lane, cmd_pos[j], 0); setSpeed(ego, v_new[j]); and if changed[j], setSpeed(lead, lead_next[j]).
PyObject* mirror(PyObject*, PyObject* args) {
    PyObject *o_mirror, *o_pos, *o_v, *o_changed, *o_next;
    if (!PyArg_ParseTuple(args, "OOOOO", &o_mirror, &o_pos, &o_v, &o_changed, &o_next)) return nullptr;
    const Py_ssize_t k = static_cast<Py_ssize_t>(slots.size());
    Buffers b(5);
    auto* mask = b.take<bool>(o_mirror, k, "mirror");
    auto* pos = b.take<double>(o_pos, k, "cmd_pos");
    auto* v = b.take<double>(o_v, k, "v_new");
    auto* changed = b.take<bool>(o_changed, k, "changed");
    auto* next = b.take<double>(o_next, k, "lead_next");
    if (b.failed) return nullptr;
    for (Py_ssize_t j = 0; j < k; ++j) {
        if (!mask[j]) continue;
        const Slot& s = slots[j];
        try {
            move_to(s.ego, s.lane, pos[j], 0);
            set_speed(s.ego, v[j]);
            if (changed[j]) set_speed(s.lead, next[j]);
        } catch (const std::exception& e) {
            return sumo_error("moveTo/setSpeed", s.ego, e.what());
        } catch (...) {
            return sumo_error("moveTo/setSpeed", s.ego, "unknown C++ exception");
        }
    }
    Py_RETURN_NONE;
}

// leaders(busy, sensor_range, ego_min_gap, lead_next, acc_next, ok, gap, ls, la, starting, active, changes):
// for each slot j with busy[j], what SharedRoads.run's step 4 does in Python: getLeader(ego, range);
// a leader within range (gap + ego_min_gap <= range) gives ok, gap + ego_min_gap, and the lead's speed and
// acceleration (lead_next, acc_next for the slot's own lead, else getSpeed/getAcceleration); none gives
// False, inf, NaN, NaN. A starting slot starts (starting False, active True); a running one counts a
// change of leader id in changes[j].
PyObject* leaders(PyObject*, PyObject* args) {
    PyObject *o_busy, *o_range, *o_next, *o_acc, *o_ok, *o_gap, *o_ls, *o_la, *o_start, *o_active, *o_changes;
    double ego_min_gap;
    if (!PyArg_ParseTuple(args, "OOdOOOOOOOOO", &o_busy, &o_range, &ego_min_gap, &o_next, &o_acc, &o_ok, &o_gap,
                          &o_ls, &o_la, &o_start, &o_active, &o_changes))
        return nullptr;
    const Py_ssize_t k = static_cast<Py_ssize_t>(slots.size());
    Buffers b(11);
    auto* busy = b.take<bool>(o_busy, k, "busy");
    auto* range = b.take<double>(o_range, k, "sensor_range");
    auto* next = b.take<double>(o_next, k, "lead_next");
    auto* acc = b.take<double>(o_acc, k, "acc_next");
    auto* ok = b.take<bool>(o_ok, k, "ok");
    auto* gap = b.take<double>(o_gap, k, "gap");
    auto* ls = b.take<double>(o_ls, k, "ls");
    auto* la = b.take<double>(o_la, k, "la");
    auto* starting = b.take<bool>(o_start, k, "starting");
    auto* active = b.take<bool>(o_active, k, "active");
    auto* changes = b.take<long long>(o_changes, k, "changes");
    if (b.failed) return nullptr;
    const double inf = Py_HUGE_VAL, nan = Py_NAN;
    for (Py_ssize_t j = 0; j < k; ++j) {
        if (!busy[j]) continue;
        Slot& s = slots[j];
        std::string lid;
        try {
            std::pair<std::string, double> got = get_leader(s.ego, range[j]);
            if (!got.first.empty() && got.second + ego_min_gap <= range[j]) {
                ok[j] = true;
                gap[j] = got.second + ego_min_gap;
                if (got.first == s.lead) {
                    ls[j] = next[j];
                    la[j] = acc[j];
                } else {   // not this road's lead (cannot happen on a road of its own): ask SUMO
                    ls[j] = get_speed(got.first);
                    la[j] = get_accel(got.first);
                }
                lid = std::move(got.first);
            } else {
                ok[j] = false;
                gap[j] = inf;
                ls[j] = nan;
                la[j] = nan;
            }
        } catch (const std::exception& e) {
            return sumo_error("getLeader", s.ego, e.what());
        } catch (...) {
            return sumo_error("getLeader", s.ego, "unknown C++ exception");
        }
        if (starting[j]) {
            starting[j] = false;
            active[j] = true;
        } else if (lid != s.lead_now) {
            ++changes[j];
        }
        s.lead_now = std::move(lid);
    }
    Py_RETURN_NONE;
}

PyMethodDef methods[] = {
    {"load", load, METH_VARARGS, "load(path): find the libsumo functions in the loaded module at path; True if all were found."},
    {"resize", resize, METH_VARARGS, "resize(K): K empty slots."},
    {"bind", bind, METH_VARARGS, "bind(j, ego_id, lead_id, lane_id): the vehicles of slot j."},
    {"mirror", mirror, METH_VARARGS, "mirror(mirror, cmd_pos, v_new, changed, lead_next): the egos mirrored, the leads commanded."},
    {"leaders", leaders, METH_VARARGS, "leaders(busy, sensor_range, ego_min_gap, lead_next, acc_next, ok, gap, ls, la, "
                                       "starting, active, changes): each ego's leader after the step."},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "_slot_calls",
                      "The per-slot libsumo calls of cosim.batch.shared_roads.SharedRoads in C++ loops.", -1, methods};

}  // namespace

PyMODINIT_FUNC PyInit__slot_calls() { return PyModule_Create(&module); }
