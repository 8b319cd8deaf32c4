/* The uploaded schedule in EEPROM; see store.h and docs/link.md. */
#include "store.h"

#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>

#include "upload.h"

enum {
    RING_BYTES = 32,             /* two chunks: one written while the next is received */
    VERIFY_BYTES_PER_TICK = 128, /* read-back: ~0.9 ms of a tick */
    TIMEOUT_TICKS = 250          /* 5 s without a chunk abandons a reception */
};
_Static_assert(RING_BYTES >= 2 * LINE_DATA_MAX && (RING_BYTES & (RING_BYTES - 1)) == 0 && RING_BYTES <= 128,
               "ring: a power of two holding two chunks, indices wrap as uint8_t");
_Static_assert(STORE_SLOT_BYTES <= 0xffff && STORE_POINTER1 >= STORE_POINTER0 + STORE_POINTER_BYTES
               && STORE_SLOT0 >= STORE_POINTER1 + STORE_POINTER_BYTES, "layout");

typedef enum { PH_IDLE = 0, PH_RECV, PH_DRAIN, PH_VERIFY, PH_POINTER, PH_DONE, PH_FAIL } phase_t;

/* Bytes waiting for the EEPROM, written in order from ring_addr on by the EE_READY interrupt. */
static volatile uint8_t ring[RING_BYTES];
static volatile uint8_t ring_head, ring_tail;
static volatile uint16_t ring_addr;

static upload_t up;
static uint8_t phase;
static uint16_t quiet_ticks, verify_at, verify_crc;
static uint8_t target_slot, target_copy, target_seq;

static uint8_t have_stored, active_slot, active_copy, newest_seq;
static uint16_t stored_crc, stored_bytes;
static sched_t stored;

static uint8_t ee_read(uint16_t addr)
{
    return eeprom_read_byte((const uint8_t *)(uintptr_t)addr);
}

/* sched_read_fn has no context argument: one reader per slot. */
static uint8_t read_slot0(uint16_t offset)
{
    return ee_read((uint16_t)(STORE_SLOT0 + offset));
}

static uint8_t read_slot1(uint16_t offset)
{
    return ee_read((uint16_t)(STORE_SLOT1 + offset));
}

static sched_read_fn slot_reader(uint8_t slot)
{
    return slot ? read_slot1 : read_slot0;
}

static uint16_t slot_base(uint8_t slot)
{
    return slot ? STORE_SLOT1 : STORE_SLOT0;
}

static uint16_t copy_base(uint8_t copy)
{
    return copy ? STORE_POINTER1 : STORE_POINTER0;
}

/* Interrupts off, EEPROM idle: start writing the next queued byte (EEMWE then EEWE within
 * four cycles: two sbi instructions). */
static void write_next(void)
{
    EEAR = ring_addr;
    ring_addr = (uint16_t)(ring_addr + 1u);
    EEDR = ring[ring_tail & (RING_BYTES - 1u)];
    ring_tail = (uint8_t)(ring_tail + 1u);
    EECR |= (uint8_t)(1U << EEMWE);
    EECR |= (uint8_t)(1U << EEWE);
}

/* Fires while the EEPROM is ready (silicon: a level; simavr: once, 3.4 ms after a write). */
ISR(EE_READY_vect)
{
    if (ring_tail == ring_head) {
        EECR &= (uint8_t)~(1U << EERIE);
        return;
    }
    write_next();
}

static uint8_t ring_used(void)
{
    return (uint8_t)(ring_head - ring_tail);
}

static uint8_t ring_idle(void)
{
    return ring_used() == 0 && !(EECR & (1U << EEWE));
}

/* Queue bytes; the first of a new run of writes is started here, the rest by the interrupt. */
static void push(const uint8_t *data, uint8_t n)
{
    const uint8_t sreg = SREG;
    cli();
    for (uint8_t i = 0; i < n; i++) {
        ring[ring_head & (RING_BYTES - 1u)] = data[i];
        ring_head = (uint8_t)(ring_head + 1u);
    }
    if (!(EECR & (1U << EERIE))) {
        if (!(EECR & (1U << EEWE)))
            write_next();
        EECR |= (uint8_t)(1U << EERIE);
    }
    SREG = sreg;
}

/* Drop what is queued (an abandoned upload) and write the next bytes from addr on. */
static void ring_restart(uint16_t addr)
{
    const uint8_t sreg = SREG;
    cli();
    ring_tail = ring_head;
    ring_addr = addr;
    SREG = sreg;
}

static uint16_t rd16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static uint16_t record_crc(const uint8_t *rec)
{
    uint16_t crc = 0xFFFFu;
    for (uint8_t i = 0; i < STORE_POINTER_BYTES - 2u; i++)
        crc = line_crc16_update(crc, rec[i]);
    return crc;
}

/* A pointer copy into rec; 1 if it is a valid record of this format. */
static uint8_t read_record(uint8_t copy, uint8_t *rec)
{
    for (uint8_t i = 0; i < STORE_POINTER_BYTES; i++)
        rec[i] = ee_read((uint16_t)(copy_base(copy) + i));
    const uint16_t bytes = rd16(&rec[6]);
    return rec[0] == 'O' && rec[1] == 'P' && rec[2] == STORE_FORMAT_VERSION && rec[4] <= 1u
           && bytes >= UPLOAD_MIN_BYTES && bytes <= STORE_SLOT_BYTES && rd16(&rec[10]) == record_crc(rec);
}

static void use_slot(uint8_t slot, uint8_t copy, uint16_t bytes)
{
    have_stored = 1;
    active_slot = slot;
    active_copy = copy;
    stored_bytes = bytes;
    stored_crc = (uint16_t)(ee_read((uint16_t)(slot_base(slot) + bytes - 2u))
                            | (uint16_t)((uint16_t)ee_read((uint16_t)(slot_base(slot) + bytes - 1u)) << 8));
}

void store_init(void)
{
    uint8_t rec[2][STORE_POINTER_BYTES];
    const uint8_t valid0 = read_record(0, rec[0]), valid1 = read_record(1, rec[1]);
    /* sequence numbers wrap: copy 1 is newer when it is 1..127 ahead */
    const uint8_t first = valid1 && (!valid0 || (uint8_t)(rec[1][3] - rec[0][3] - 1u) < 127u) ? 1u : 0u;
    have_stored = 0;
    active_copy = 1; /* none: the first upload writes copy 0 */
    newest_seq = valid0 || valid1 ? rec[first][3] : 0;
    for (uint8_t k = 0; k < 2 && !have_stored; k++) {
        const uint8_t copy = k ? (uint8_t)(1u - first) : first;
        if (!(copy ? valid1 : valid0))
            continue;
        const uint8_t *r = rec[copy];
        if (sched_open(&stored, slot_reader(r[4]), rd16(&r[6])) == SCHED_OK)
            use_slot(r[4], copy, rd16(&r[6]));
    }
    upload_init(&up);
    phase = PH_IDLE;
}

const sched_t *store_schedule(void)
{
    return have_stored ? &stored : 0;
}

uint16_t store_image_crc(void)
{
    return stored_crc;
}

uint8_t store_upload_state(void)
{
    switch (phase) {
    case PH_IDLE: return STORE_UP_IDLE;
    case PH_RECV: return STORE_UP_RECV;
    case PH_DONE: return STORE_UP_DONE;
    case PH_FAIL: return STORE_UP_FAIL;
    default: return STORE_UP_SAVE;
    }
}

uint8_t store_busy(void)
{
    const uint8_t s = store_upload_state();
    return s == STORE_UP_RECV || s == STORE_UP_SAVE;
}

uint16_t store_upload_bytes(void)
{
    return up.next;
}

uint8_t store_begin(const line_cmd_t *cmd)
{
    if (store_upload_state() == STORE_UP_SAVE)
        return LINE_ERR_UPLOAD_BUSY;
    const uint8_t code = upload_begin(&up, cmd, STORE_SLOT_BYTES);
    if (code != LINE_OK)
        return code;
    target_slot = have_stored ? (uint8_t)(1u - active_slot) : 0u;
    ring_restart(slot_base(target_slot));
    quiet_ticks = 0;
    phase = PH_RECV;
    return LINE_OK;
}

uint8_t store_can_take(uint8_t n)
{
    return (uint8_t)(RING_BYTES - ring_used()) >= n;
}

static void fail(void)
{
    /* The check of the new slot opened it into `stored` (no run can use it while saving):
     * then the schedule in force is opened again (it is untouched in its own slot). */
    const uint8_t reopen = have_stored && (phase == PH_VERIFY || phase == PH_POINTER);
    upload_fail(&up);
    ring_restart(0);
    phase = PH_FAIL;
    if (reopen && sched_open(&stored, slot_reader(active_slot), stored_bytes) != SCHED_OK)
        have_stored = 0;
}

/* The pointer record naming the slot being saved. */
static void make_record(uint8_t *rec)
{
    rec[0] = 'O';
    rec[1] = 'P';
    rec[2] = STORE_FORMAT_VERSION;
    rec[3] = target_seq;
    rec[4] = target_slot;
    rec[5] = 0;
    rec[6] = (uint8_t)up.size;
    rec[7] = (uint8_t)(up.size >> 8);
    rec[8] = (uint8_t)up.crc;
    rec[9] = (uint8_t)(up.crc >> 8);
    const uint16_t crc = record_crc(rec);
    rec[10] = (uint8_t)crc;
    rec[11] = (uint8_t)(crc >> 8);
}

uint8_t store_chunk(const line_cmd_t *cmd)
{
    uint8_t write = 0;
    const uint8_t code = upload_chunk(&up, cmd, &write);
    if (code != LINE_OK) {
        if (up.state == UPLOAD_FAILED && phase == PH_RECV)
            fail();
        return code;
    }
    if (write) {
        push(cmd->data, cmd->data_len);
        quiet_ticks = 0;
        if (up.state == UPLOAD_COMPLETE)
            phase = PH_DRAIN;
    }
    return LINE_OK;
}

/* All bytes read back and matching the `load` CRC, and sched_open accepts the slot: write the
 * older pointer copy to name it. */
static void verify_step(void)
{
    const uint16_t base = slot_base(target_slot);
    for (uint8_t k = 0; k < VERIFY_BYTES_PER_TICK && verify_at < up.size; k++, verify_at++)
        verify_crc = line_crc16_update(verify_crc, ee_read((uint16_t)(base + verify_at)));
    if (verify_at < up.size)
        return;
    if (verify_crc != up.crc || sched_open(&stored, slot_reader(target_slot), up.size) != SCHED_OK) {
        fail();
        return;
    }
    uint8_t rec[STORE_POINTER_BYTES];
    target_copy = (uint8_t)(1u - active_copy);
    target_seq = (uint8_t)(newest_seq + 1u);
    make_record(rec);
    ring_restart(copy_base(target_copy));
    push(rec, STORE_POINTER_BYTES);
    phase = PH_POINTER;
}

/* The pointer copy is written: read it back; only now is the new schedule in force. */
static void switch_step(void)
{
    uint8_t rec[STORE_POINTER_BYTES], want[STORE_POINTER_BYTES];
    make_record(want);
    uint8_t same = read_record(target_copy, rec);
    for (uint8_t i = 0; i < STORE_POINTER_BYTES; i++)
        same = (uint8_t)(same & (rec[i] == want[i]));
    if (!same) {
        fail();
        return;
    }
    newest_seq = target_seq;
    use_slot(target_slot, target_copy, up.size);
    phase = PH_DONE;
}

void store_tick(void)
{
    switch (phase) {
    case PH_RECV:
        if (++quiet_ticks >= TIMEOUT_TICKS)
            fail();
        break;
    case PH_DRAIN:
        if (ring_idle()) {
            verify_at = 0;
            verify_crc = 0xFFFFu;
            phase = PH_VERIFY;
        }
        break;
    case PH_VERIFY:
        verify_step();
        break;
    case PH_POINTER:
        if (ring_idle())
            switch_step();
        break;
    default:
        break;
    }
}
