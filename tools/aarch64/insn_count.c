/* A QEMU user-mode plugin (QEMU 7.2 plugin API, version 1) that counts the
 * guest instructions each rivermap module executes. Built for the host by
 * tools/aarch64/insn.sh; loaded with
 *   qemu-aarch64 -plugin libinsn_count.so,out=FILE -L SYSROOT rivermap run ... --insn-markers
 *
 * The program marks each step of a module with getpid() calls whose ignored
 * arguments carry a magic word, an operation and the module's index
 * (platform/runtime/insn_marker.hpp). Every translated block adds its
 * instruction count to the bucket of the module its thread (vCPU) is in, or to
 * "outside" between steps (runtime, replay, I/O). Counts are exact to one
 * block: the block that ends in the marking svc still counts for the side it
 * started on.
 *
 * Only the few API entry points used here are declared: the header is not in
 * any Debian package. Their types follow QEMU 7.2's include/qemu/qemu-plugin.h. */
#include <inttypes.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

typedef uint64_t qemu_plugin_id_t;
struct qemu_plugin_tb;
typedef struct qemu_info_t qemu_info_t;
enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS };
typedef void (*udata_cb_t)(qemu_plugin_id_t, void*);
typedef void (*vcpu_simple_cb_t)(qemu_plugin_id_t, unsigned int);
typedef void (*vcpu_udata_cb_t)(unsigned int, void*);
typedef void (*tb_trans_cb_t)(qemu_plugin_id_t, struct qemu_plugin_tb*);
typedef void (*syscall_cb_t)(qemu_plugin_id_t, unsigned int, int64_t, uint64_t, uint64_t, uint64_t, uint64_t,
                             uint64_t, uint64_t, uint64_t, uint64_t);
void qemu_plugin_register_vcpu_init_cb(qemu_plugin_id_t, vcpu_simple_cb_t);
void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t, tb_trans_cb_t);
void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb*, vcpu_udata_cb_t, enum qemu_plugin_cb_flags, void*);
void qemu_plugin_register_vcpu_syscall_cb(qemu_plugin_id_t, syscall_cb_t);
void qemu_plugin_register_atexit_cb(qemu_plugin_id_t, udata_cb_t, void*);
size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb*);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

/* Must match platform/runtime/insn_marker.hpp. */
#define MARK_MAGIC 0x72697665726d6170ULL
#define OP_DECLARE 1u
#define OP_ENTER 2u
#define OP_LEAVE 3u
#define NAME_BYTES 32
#define AARCH64_NR_GETPID 172

#define MAX_VCPUS 256  /* guest threads alive at once, in user mode */
#define MAX_MODULES 64 /* bucket 0: outside any step; 1 + i: module i */

static uint64_t counts[MAX_VCPUS][MAX_MODULES + 1];
static uint64_t steps[MAX_VCPUS][MAX_MODULES + 1];
static unsigned current[MAX_VCPUS];
static char names[MAX_MODULES][NAME_BYTES + 1];
static uint64_t lost; /* instructions of vCPUs beyond MAX_VCPUS */
static uint64_t bad_marks;
static char out_path[4096];

static void on_block(unsigned int vcpu, void* n_insns) {
  if (vcpu < MAX_VCPUS) {
    counts[vcpu][current[vcpu]] += (uint64_t)(uintptr_t)n_insns;
  } else {
    __atomic_fetch_add(&lost, (uint64_t)(uintptr_t)n_insns, __ATOMIC_RELAXED);
  }
}

static void on_translate(qemu_plugin_id_t id, struct qemu_plugin_tb* tb) {
  (void)id;
  const size_t n = qemu_plugin_tb_n_insns(tb);
  qemu_plugin_register_vcpu_tb_exec_cb(tb, on_block, QEMU_PLUGIN_CB_NO_REGS, (void*)(uintptr_t)n);
}

static void on_vcpu_init(qemu_plugin_id_t id, unsigned int vcpu) {
  (void)id;
  if (vcpu < MAX_VCPUS) current[vcpu] = 0; /* a new thread starts outside */
}

static void on_syscall(qemu_plugin_id_t id, unsigned int vcpu, int64_t num, uint64_t a1, uint64_t a2,
                       uint64_t a3, uint64_t a4, uint64_t a5, uint64_t a6, uint64_t a7, uint64_t a8) {
  (void)id;
  (void)a7;
  (void)a8;
  if (num != AARCH64_NR_GETPID || a1 != MARK_MAGIC || vcpu >= MAX_VCPUS) return;
  const unsigned op = (unsigned)(a2 >> 32);
  const uint64_t index = a2 & 0xffffffffu;
  if (index >= MAX_MODULES) {
    __atomic_fetch_add(&bad_marks, 1, __ATOMIC_RELAXED);
    return;
  }
  if (op == OP_DECLARE) {
    const uint64_t words[4] = {a3, a4, a5, a6};
    memcpy(names[index], words, NAME_BYTES);
    names[index][NAME_BYTES] = '\0';
  } else if (op == OP_ENTER) {
    current[vcpu] = (unsigned)index + 1;
    ++steps[vcpu][index + 1];
  } else if (op == OP_LEAVE) {
    current[vcpu] = 0;
  } else {
    __atomic_fetch_add(&bad_marks, 1, __ATOMIC_RELAXED);
  }
}

static void on_exit(qemu_plugin_id_t id, void* unused) {
  (void)id;
  (void)unused;
  FILE* f = fopen(out_path, "w");
  if (!f) {
    fprintf(stderr, "insn_count: cannot write %s\n", out_path);
    return;
  }
  uint64_t total = lost;
  fprintf(f, "{\"modules\": [");
  int first = 1;
  for (unsigned m = 0; m < MAX_MODULES; ++m) {
    uint64_t n = 0, s = 0;
    for (unsigned v = 0; v < MAX_VCPUS; ++v) {
      n += counts[v][m + 1];
      s += steps[v][m + 1];
    }
    total += n;
    if (names[m][0] == '\0' && n == 0) continue;
    /* Module names are identifiers: no escaping needed. */
    fprintf(f, "%s\n  {\"index\": %u, \"name\": \"%s\", \"instructions\": %" PRIu64 ", \"steps\": %" PRIu64 "}",
            first ? "" : ",", m, names[m], n, s);
    first = 0;
  }
  uint64_t outside = 0;
  for (unsigned v = 0; v < MAX_VCPUS; ++v) outside += counts[v][0];
  total += outside;
  fprintf(f,
          "\n],\n \"outside_steps\": %" PRIu64 ", \"lost\": %" PRIu64 ", \"bad_marks\": %" PRIu64
          ", \"total\": %" PRIu64 "}\n",
          outside, lost, bad_marks, total);
  fclose(f);
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id, const qemu_info_t* info,
                                                              int argc, char** argv) {
  (void)info;
  snprintf(out_path, sizeof out_path, "insn_count.json");
  for (int i = 0; i < argc; ++i) {
    if (strncmp(argv[i], "out=", 4) == 0) {
      snprintf(out_path, sizeof out_path, "%s", argv[i] + 4);
    } else {
      fprintf(stderr, "insn_count: unknown argument '%s' (takes out=FILE)\n", argv[i]);
      return -1;
    }
  }
  qemu_plugin_register_vcpu_init_cb(id, on_vcpu_init);
  qemu_plugin_register_vcpu_tb_trans_cb(id, on_translate);
  qemu_plugin_register_vcpu_syscall_cb(id, on_syscall);
  qemu_plugin_register_atexit_cb(id, on_exit, NULL);
  return 0;
}
