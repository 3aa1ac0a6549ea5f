/*
 * icount.c: a QEMU TCG plugin that counts executed guest instructions exactly and prints the
 * running count every time the guest executes the instruction at address `mark`.
 *
 *   qemu-system-arm ... -plugin ./icount.so,mark=0x1234
 *
 * prints to QEMU's log (-d plugin; stderr unless -D) one line per hit:  "icount-mark <count>"
 * and at exit:                                                        "icount-total <count>"
 * With `profile=on` it also prints at exit, for every translated block, the instructions it
 * executed: "icount-tb <hex start address> <instructions>" (a block translated twice gets two
 * lines; sum them), for a per-function profile with the ELF's symbols.
 * With `window=N` (and a mark) the profile counts only inside marked regions (between the
 * (2k+1)-th and (2k+2)-th hit) after the first N hits: e.g. only the agent steps, without the
 * image's checks. It counts with a callback per block instead of an inline add (slower).
 * where <count> includes the instructions of the translation block holding the marker (the
 * same for every hit, so differences between hits are exact instruction counts).
 *
 * Debian's QEMU 7.2 is built with the plugin API but ships no qemu-plugin.h, so the handful
 * of API entry points used here are declared below from the documented interface (plugin API
 * version 1, QEMU 6.0 to 8.x). Counting is done with an inline add per translation block:
 * exact as long as blocks run to their end (true for straight-line guest code; an exception
 * in the middle of a block would over-count it, and the images take none while measuring).
 */
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef uint64_t qemu_plugin_id_t;
typedef struct qemu_info_t qemu_info_t; /* opaque here: only passed through */
struct qemu_plugin_tb;
struct qemu_plugin_insn;

enum qemu_plugin_cb_flags { QEMU_PLUGIN_CB_NO_REGS = 0 };
enum qemu_plugin_op { QEMU_PLUGIN_INLINE_ADD_U64 = 0 };

typedef void (*tb_trans_cb)(qemu_plugin_id_t id, struct qemu_plugin_tb *tb);
typedef void (*vcpu_udata_cb)(unsigned int vcpu_index, void *userdata);
typedef void (*udata_cb)(qemu_plugin_id_t id, void *userdata);

extern void qemu_plugin_register_vcpu_tb_trans_cb(qemu_plugin_id_t id, tb_trans_cb cb);
extern size_t qemu_plugin_tb_n_insns(const struct qemu_plugin_tb *tb);
extern struct qemu_plugin_insn *qemu_plugin_tb_get_insn(const struct qemu_plugin_tb *tb,
                                                        size_t idx);
extern uint64_t qemu_plugin_insn_vaddr(const struct qemu_plugin_insn *insn);
extern void qemu_plugin_register_vcpu_tb_exec_inline(struct qemu_plugin_tb *tb,
                                                     enum qemu_plugin_op op, void *ptr,
                                                     uint64_t imm);
extern void qemu_plugin_register_vcpu_insn_exec_cb(struct qemu_plugin_insn *insn,
                                                   vcpu_udata_cb cb,
                                                   enum qemu_plugin_cb_flags flags,
                                                   void *userdata);
extern void qemu_plugin_register_vcpu_tb_exec_cb(struct qemu_plugin_tb *tb, vcpu_udata_cb cb,
                                                 enum qemu_plugin_cb_flags flags,
                                                 void *userdata);
extern void qemu_plugin_register_atexit_cb(qemu_plugin_id_t id, udata_cb cb, void *userdata);
extern void qemu_plugin_outs(const char *string);

__attribute__((visibility("default"))) int qemu_plugin_version = 1;

static uint64_t executed;   /* instructions of every block entered so far */
static uint64_t mark_addr;  /* guest address to report at; 0 = none */
static int have_mark;
static int profile;
static int windowed;         /* window=N given */
static uint64_t window_skip; /* marks to pass before windows count */
static uint64_t marks;       /* marks hit so far */
static int inside;           /* in a counted window */

/* One translated block's counter (profile=on); a linked list, printed at exit. */
struct tb_count {
    uint64_t vaddr;
    uint64_t executed;
    uint64_t n; /* instructions of the block (window mode) */
    struct tb_count *next;
};
static struct tb_count *tb_list;

static void on_tb_window(unsigned int vcpu_index, void *userdata)
{
    struct tb_count *c = userdata;
    (void)vcpu_index;
    if (inside) {
        c->executed += c->n;
    }
}

static void on_mark(unsigned int vcpu_index, void *userdata)
{
    char line[64];
    (void)vcpu_index;
    (void)userdata;
    marks++;
    inside = marks > window_skip && marks % 2 == 1;
    snprintf(line, sizeof line, "icount-mark %" PRIu64 "\n", executed);
    qemu_plugin_outs(line);
}

static void on_tb_trans(qemu_plugin_id_t id, struct qemu_plugin_tb *tb)
{
    size_t n = qemu_plugin_tb_n_insns(tb);
    (void)id;
    qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64, &executed, n);
    if (profile && n > 0) {
        struct tb_count *c = calloc(1, sizeof *c);
        if (c) {
            c->vaddr = qemu_plugin_insn_vaddr(qemu_plugin_tb_get_insn(tb, 0));
            c->next = tb_list;
            tb_list = c;
            if (windowed) {
                c->n = n;
                qemu_plugin_register_vcpu_tb_exec_cb(tb, on_tb_window, QEMU_PLUGIN_CB_NO_REGS,
                                                     c);
            } else {
                qemu_plugin_register_vcpu_tb_exec_inline(tb, QEMU_PLUGIN_INLINE_ADD_U64,
                                                         &c->executed, n);
            }
        }
    }
    if (!have_mark) {
        return;
    }
    for (size_t i = 0; i < n; i++) {
        struct qemu_plugin_insn *insn = qemu_plugin_tb_get_insn(tb, i);
        if (qemu_plugin_insn_vaddr(insn) == mark_addr) {
            qemu_plugin_register_vcpu_insn_exec_cb(insn, on_mark, QEMU_PLUGIN_CB_NO_REGS, NULL);
        }
    }
}

static void on_atexit(qemu_plugin_id_t id, void *userdata)
{
    char line[64];
    (void)id;
    (void)userdata;
    snprintf(line, sizeof line, "icount-total %" PRIu64 "\n", executed);
    qemu_plugin_outs(line);
    for (struct tb_count *c = tb_list; c; c = c->next) {
        if (c->executed) {
            snprintf(line, sizeof line, "icount-tb %" PRIx64 " %" PRIu64 "\n", c->vaddr,
                     c->executed);
            qemu_plugin_outs(line);
        }
    }
}

__attribute__((visibility("default"))) int qemu_plugin_install(qemu_plugin_id_t id,
                                                               const qemu_info_t *info,
                                                               int argc, char **argv)
{
    (void)info;
    for (int i = 0; i < argc; i++) {
        if (strncmp(argv[i], "mark=", 5) == 0) {
            mark_addr = strtoull(argv[i] + 5, NULL, 0);
            have_mark = 1;
        } else if (strcmp(argv[i], "profile=on") == 0) {
            profile = 1;
        } else if (strncmp(argv[i], "window=", 7) == 0) {
            window_skip = strtoull(argv[i] + 7, NULL, 0);
            windowed = 1;
        } else {
            fprintf(stderr, "icount plugin: unknown argument %s\n", argv[i]);
            return -1;
        }
    }
    qemu_plugin_register_vcpu_tb_trans_cb(id, on_tb_trans);
    qemu_plugin_register_atexit_cb(id, on_atexit, NULL);
    return 0;
}
