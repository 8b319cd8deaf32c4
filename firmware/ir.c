/* IR obstacle sensors; see ir.h. */
#include "ir.h"

#include "hw.h"

static uint8_t active_low = CONFIG_IR_ACTIVE_LOW; /* ir.active_low, a setting */

void ir_set_active_low(uint8_t low)
{
    active_low = low;
}

void ir_safe_init(void)
{
    BOARD_IR_FL_DDR &= (uint8_t)~BOARD_IR_FL_MASK;
    BOARD_IR_FR_DDR &= (uint8_t)~BOARD_IR_FR_MASK;
    BOARD_IR_RL_DDR &= (uint8_t)~BOARD_IR_RL_MASK;
    BOARD_IR_RR_DDR &= (uint8_t)~BOARD_IR_RR_MASK;
    BOARD_IR_FL_PORT |= BOARD_IR_FL_MASK;
    BOARD_IR_FR_PORT |= BOARD_IR_FR_MASK;
    BOARD_IR_RL_PORT |= BOARD_IR_RL_MASK;
    BOARD_IR_RR_PORT |= BOARD_IR_RR_MASK;
}

uint8_t ir_read(void)
{
    uint8_t high = 0;
    if (BOARD_IR_FL_PIN & BOARD_IR_FL_MASK)
        high |= IR_FL;
    if (BOARD_IR_FR_PIN & BOARD_IR_FR_MASK)
        high |= IR_FR;
    if (BOARD_IR_RL_PIN & BOARD_IR_RL_MASK)
        high |= IR_RL;
    if (BOARD_IR_RR_PIN & BOARD_IR_RR_MASK)
        high |= IR_RR;
    return active_low ? (uint8_t)(~high & (IR_FRONT | IR_REAR)) : high;
}
