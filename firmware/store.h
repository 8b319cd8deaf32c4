/* The uploaded schedule in EEPROM (docs/link.md): two slots and a versioned, checksummed
 * pointer kept in two copies (grbl-style settings, made atomic). An upload goes into the slot
 * the pointer does not name, one byte per EEPROM-ready interrupt (a byte takes 8.5 ms on
 * silicon: never a blocking write under the 60 ms watchdog); once every byte is in, the slot
 * is read back and checked, opened with sched_open, and only then is the older pointer copy
 * rewritten to name it. A bad chunk, a wrong version or a reset at any moment leaves the
 * previous schedule in force. */
#ifndef STORE_H
#define STORE_H

#include <stdint.h>

#include "line.h"
#include "sched.h"

/* EEPROM layout (ATmega128: 4096 bytes). omnigen/link.py mirrors it; a test compares. */
enum {
    STORE_EEPROM_BYTES = 4096,
    STORE_FORMAT_VERSION = 1, /* of the pointer record */
    STORE_POINTER_BYTES = 12, /* 'O' 'P' version seq slot 0 bytes:u16 image_crc:u16 crc:u16 */
    STORE_POINTER0 = 0x000,
    STORE_POINTER1 = 0x010,
    STORE_SLOT0 = 0x040,
    STORE_SLOT_BYTES = 2016,
    STORE_SLOT1 = STORE_SLOT0 + STORE_SLOT_BYTES
};
_Static_assert(STORE_SLOT1 + STORE_SLOT_BYTES == STORE_EEPROM_BYTES, "two slots fill the EEPROM");

/* Upload progress, as the status line names it (omnigen.protocol.UPLOAD_STATES). */
typedef enum {
    STORE_UP_IDLE = 0, /* no upload since reset */
    STORE_UP_RECV,     /* receiving chunks */
    STORE_UP_SAVE,     /* all received: writing, reading back, switching the pointer */
    STORE_UP_DONE,     /* the last upload is stored and in force */
    STORE_UP_FAIL      /* the last upload was abandoned; the previous schedule stands */
} store_up_t;

/* Read the pointer copies and open the schedule they name (boot: a full CRC pass, <= 2 KiB). */
void store_init(void);
/* The stored schedule opened and at s = 0, or 0 when there is none valid. */
const sched_t *store_schedule(void);
/* Its image CRC (the image's last two bytes). */
uint16_t store_image_crc(void);
/* An upload is being received or saved: nothing may read the EEPROM meanwhile (`run`). */
uint8_t store_busy(void);
uint8_t store_upload_state(void);
uint16_t store_upload_bytes(void);
/* `load`: LINE_OK or a refusal (version, size, LINE_ERR_UPLOAD_BUSY while saving). */
uint8_t store_begin(const line_cmd_t *cmd);
/* The write queue has room for a chunk of n bytes (else the chunk waits: the reply with it). */
uint8_t store_can_take(uint8_t n);
/* `data`: LINE_OK or a refusal (core/upload.h); queues the bytes for writing. */
uint8_t store_chunk(const line_cmd_t *cmd);
/* Once per control tick, right after it: timeouts and the read-back / open / switch steps. */
void store_tick(void);

#endif
