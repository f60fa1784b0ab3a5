/*
 * c28x_model.h - forced in front of every source of the C28x-model host build (gcc -include, see
 * hil/board/firmware.py); never included by name, and not part of a board build.
 *
 * The TMS320C28x has no 8-bit type: char is 16 bits, and the uint8_t that C2000Ware provides is
 * a 16-bit type. Code that is right only because uint8_t is 8 bits wide (a byte that wraps at 255,
 * a memset or memcpy count of uint8_t elements that assumes one element is one char) compiles
 * cleanly on this machine and breaks on the part. Here the 8-bit types become 16 bits wide, as
 * there, so that code breaks here too and the tests see it: the frames must still be byte for
 * byte those of the normal build and of cantools.
 *
 * What it cannot model: char stays 8 bits (so sizeof counts 8-bit units, where the part counts
 * 16-bit ones) and int stays 32 bits (on the C28x it is 16: board.c keeps every quantity that can
 * exceed 16 bits in an explicit 32-bit type, and -Wconversion catches implicit narrowing).
 */
#ifndef HIL_C28X_MODEL_H
#define HIL_C28X_MODEL_H

#include <stdint.h> /* first, so its own uint8_t typedef is done before the names are taken over */

typedef uint16_t hil_c28x_uint8;
typedef int16_t hil_c28x_int8;

#define uint8_t hil_c28x_uint8
#define int8_t hil_c28x_int8
#define uint_least8_t hil_c28x_uint8
#define int_least8_t hil_c28x_int8

#define HIL_C28X_MODEL 1

/* the build fails here if the model did not take (a negative array size is a compile error) */
typedef int hil_c28x_model_in_force[(sizeof(uint8_t) == 2u && (uint8_t)(0xffu + 1u) == 0x100u) ? 1 : -1];

#endif /* HIL_C28X_MODEL_H */
