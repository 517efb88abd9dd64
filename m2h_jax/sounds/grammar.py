"""Small sentence grammars (our own word lists, no external text) for the synthetic speakers.

Each language has subject phrases, verb phrases (already agreeing with a 3rd-person singular
subject), complements and openers; a sentence draws one of each through a template, so every
grammar yields tens of thousands of distinct sentences. English is larger (6 of 10 speakers).
"""

from __future__ import annotations

import numpy as np

_EN = {
    "subj": (
        "The old farmer", "My younger sister", "A tired doctor", "The little boy",
        "Our new neighbour", "The tall police officer", "Every student", "The baker",
        "My grandmother", "A quiet engineer", "The captain of the team", "Her best friend",
        "The shop keeper", "A young musician", "The bus driver", "Nobody in the village",
        "The manager", "His uncle", "A clever girl", "The night nurse",
    ),
    "verb": (
        "walked to the market", "bought a loaf of fresh bread", "painted the garden fence",
        "read the morning paper", "fixed the broken window", "cooked a large pot of soup",
        "found an old letter", "carried the heavy boxes upstairs", "watered the tomato plants",
        "lost the keys again", "wrote a long report", "sold the red bicycle",
        "cleaned the kitchen floor", "called the office twice", "opened a small bakery",
        "planted three apple trees", "missed the last train", "sang a song for the children",
        "counted the coins on the table", "washed the blue car",
    ),
    "when": (
        "early this morning", "after lunch", "on a rainy Tuesday", "before the storm",
        "late last night", "every single weekend", "at half past seven", "in the spring",
        "during the holidays", "two days ago", "while it was snowing", "just before dinner",
    ),
    "where": (
        "near the river", "in the city centre", "behind the old church", "at the station",
        "on the second floor", "by the harbour", "in a hurry", "next to the school",
        "across the street", "without any help", "in the small garden", "at the library",
    ),
    "open": (
        "Well,", "To be honest,", "Believe it or not,", "As you know,", "Yesterday,",
        "Of course,", "Surprisingly,", "I think", "Apparently,", "In the end,",
    ),
    "ask": (
        "Did you know that", "Is it true that", "Have you heard that", "Who told you that",
    ),
    "tail": (
        "and then went home.", "but nobody noticed.", "and everyone was happy.",
        "because it was cheap.", "and it took all day.", "so we were late.",
        "which was a big surprise.", "and then sat down for tea.",
    ),
}

_FR = {
    "subj": (
        "Le vieux professeur", "Ma petite soeur", "Notre voisin", "Le boulanger",
        "La directrice", "Mon grand-père", "Un jeune musicien", "Le chauffeur de bus",
        "Cette étudiante", "Le médecin du village", "Son meilleur ami", "La fleuriste",
    ),
    "verb": (
        "lit le journal", "prépare une soupe aux légumes", "répare la fenêtre cassée",
        "achète du pain frais", "écrit une longue lettre", "cherche ses clés",
        "arrose les fleurs du jardin", "vend sa bicyclette rouge", "chante une chanson",
        "nettoie la cuisine", "attend le dernier train", "ouvre une petite boutique",
    ),
    "when": (
        "ce matin", "tous les dimanches", "après le déjeuner", "avant la pluie",
        "hier soir", "pendant les vacances", "à sept heures", "au printemps",
    ),
    "where": (
        "près de la gare", "dans la cuisine", "au bord de la rivière", "en centre ville",
        "derrière l'église", "au deuxième étage", "à la bibliothèque", "sur la place",
    ),
    "open": ("Alors,", "En fait,", "Bien sûr,", "Franchement,", "Hier,", "Je crois que"),
    "ask": ("Est-ce que tu sais que", "C'est vrai que", "Tu as entendu que"),
    "tail": (
        "et puis il rentre.", "mais personne ne le voit.", "et tout le monde est content.",
        "parce que c'est moins cher.", "et cela prend toute la journée.",
    ),
}

_DE = {
    "subj": (
        "Der alte Lehrer", "Meine kleine Schwester", "Unser Nachbar", "Der Bäcker",
        "Die Direktorin", "Mein Großvater", "Ein junger Musiker", "Der Busfahrer",
        "Die Studentin", "Der Arzt aus dem Dorf", "Sein bester Freund", "Die Gärtnerin",
    ),
    "verb": (
        "liest die Zeitung", "kocht eine große Suppe", "repariert das kaputte Fenster",
        "kauft frisches Brot", "schreibt einen langen Brief", "sucht den Schlüssel",
        "gießt die Blumen im Garten", "verkauft das rote Fahrrad", "singt ein Lied",
        "putzt die Küche", "wartet auf den letzten Zug", "öffnet einen kleinen Laden",
    ),
    "when": (
        "heute Morgen", "jeden Sonntag", "nach dem Mittagessen", "vor dem Regen",
        "gestern Abend", "in den Ferien", "um sieben Uhr", "im Frühling",
    ),
    "where": (
        "am Bahnhof", "in der Küche", "am Fluss", "in der Stadtmitte", "hinter der Kirche",
        "im zweiten Stock", "in der Bibliothek", "auf dem Marktplatz",
    ),
    "open": ("Also,", "Eigentlich", "Natürlich", "Ehrlich gesagt,", "Gestern", "Ich glaube,"),
    "ask": ("Weißt du, ob", "Stimmt es, dass", "Hast du gehört, dass"),
    "tail": (
        "und geht dann nach Hause.", "aber niemand merkt es.", "und alle sind zufrieden.",
        "weil es billiger ist.", "und das dauert den ganzen Tag.",
    ),
}

_ES = {
    "subj": (
        "El viejo profesor", "Mi hermana pequeña", "Nuestro vecino", "El panadero",
        "La directora", "Mi abuelo", "Un joven músico", "El conductor del autobús",
        "La estudiante", "El médico del pueblo", "Su mejor amigo", "La jardinera",
    ),
    "verb": (
        "lee el periódico", "prepara una sopa de verduras", "arregla la ventana rota",
        "compra pan fresco", "escribe una carta larga", "busca las llaves",
        "riega las flores del jardín", "vende la bicicleta roja", "canta una canción",
        "limpia la cocina", "espera el último tren", "abre una pequeña tienda",
    ),
    "when": (
        "esta mañana", "todos los domingos", "después del almuerzo", "antes de la lluvia",
        "anoche", "durante las vacaciones", "a las siete", "en primavera",
    ),
    "where": (
        "cerca de la estación", "en la cocina", "junto al río", "en el centro",
        "detrás de la iglesia", "en el segundo piso", "en la biblioteca", "en la plaza",
    ),
    "open": ("Bueno,", "La verdad,", "Por supuesto,", "Sinceramente,", "Ayer", "Creo que"),
    "ask": ("¿Sabes que", "¿Es verdad que", "¿Has oído que"),
    "tail": (
        "y luego vuelve a casa.", "pero nadie lo nota.", "y todos están contentos.",
        "porque es más barato.", "y tarda todo el día.",
    ),
}

_IT = {
    "subj": (
        "Il vecchio professore", "Mia sorella minore", "Il nostro vicino", "Il fornaio",
        "La direttrice", "Mio nonno", "Un giovane musicista", "L'autista dell'autobus",
        "La studentessa", "Il medico del paese", "Il suo migliore amico", "La giardiniera",
    ),
    "verb": (
        "legge il giornale", "prepara una zuppa di verdure", "ripara la finestra rotta",
        "compra il pane fresco", "scrive una lunga lettera", "cerca le chiavi",
        "innaffia i fiori del giardino", "vende la bicicletta rossa", "canta una canzone",
        "pulisce la cucina", "aspetta l'ultimo treno", "apre un piccolo negozio",
    ),
    "when": (
        "stamattina", "ogni domenica", "dopo pranzo", "prima della pioggia",
        "ieri sera", "durante le vacanze", "alle sette", "in primavera",
    ),
    "where": (
        "vicino alla stazione", "in cucina", "lungo il fiume", "in centro",
        "dietro la chiesa", "al secondo piano", "in biblioteca", "in piazza",
    ),
    "open": ("Allora,", "In realtà", "Certo,", "Sinceramente,", "Ieri", "Credo che"),
    "ask": ("Sai che", "È vero che", "Hai sentito che"),
    "tail": (
        "e poi torna a casa.", "ma nessuno se ne accorge.", "e tutti sono contenti.",
        "perché costa meno.", "e ci vuole tutto il giorno.",
    ),
}

_PT = {
    "subj": (
        "O velho professor", "Minha irmã mais nova", "O nosso vizinho", "O padeiro",
        "A diretora", "Meu avô", "Um jovem músico", "O motorista do ônibus",
        "A estudante", "O médico da cidade", "O seu melhor amigo", "A jardineira",
    ),
    "verb": (
        "lê o jornal", "prepara uma sopa de legumes", "conserta a janela quebrada",
        "compra pão fresco", "escreve uma carta longa", "procura as chaves",
        "rega as flores do jardim", "vende a bicicleta vermelha", "canta uma canção",
        "limpa a cozinha", "espera o último trem", "abre uma pequena loja",
    ),
    "when": (
        "hoje de manhã", "todos os domingos", "depois do almoço", "antes da chuva",
        "ontem à noite", "durante as férias", "às sete horas", "na primavera",
    ),
    "where": (
        "perto da estação", "na cozinha", "na beira do rio", "no centro",
        "atrás da igreja", "no segundo andar", "na biblioteca", "na praça",
    ),
    "open": ("Então,", "Na verdade,", "Claro,", "Sinceramente,", "Ontem", "Acho que"),
    "ask": ("Você sabia que", "É verdade que", "Você ouviu que"),
    "tail": (
        "e depois volta para casa.", "mas ninguém percebe.", "e todos ficam contentes.",
        "porque é mais barato.", "e demora o dia todo.",
    ),
}

GRAMMARS: dict[str, dict[str, tuple[str, ...]]] = {
    "en": _EN, "fr": _FR, "de": _DE, "es": _ES, "it": _IT, "pt": _PT,
}

# Templates over the slots; "." or "?" is appended unless the last slot ends the sentence.
_TEMPLATES: tuple[tuple[str, ...], ...] = (
    ("subj", "verb", "when"),
    ("subj", "verb", "where"),
    ("open", "subj", "verb", "where", "when"),
    ("subj", "verb", "tail"),
    ("when", "subj", "verb"),
    ("ask", "subj", "verb", "when", "?"),
    ("open", "subj", "verb", "tail"),
    ("subj", "verb", "where", "tail"),
)


def sentence(lang: str, rng: np.random.Generator) -> str:
    """One random sentence in `lang` (capitalized, with final punctuation)."""
    g = GRAMMARS[lang]
    template = _TEMPLATES[int(rng.integers(len(_TEMPLATES)))]
    words: list[str] = []
    for slot in template:
        if slot == "?":
            continue
        phrase = g[slot][int(rng.integers(len(g[slot])))]
        if words and slot == "subj":  # sentence-initial capital only
            phrase = phrase[0].lower() + phrase[1:]
        words.append(phrase)
    text = " ".join(words)
    text = text[0].upper() + text[1:]
    if template[-1] == "?":
        return text + "?"
    return text if text.endswith((".", "?", "!")) else text + "."


def grammar_size(lang: str) -> int:
    """Number of distinct sentences the grammar can produce (for the report)."""
    g = GRAMMARS[lang]
    total = 0
    for template in _TEMPLATES:
        n = 1
        for slot in template:
            if slot != "?":
                n *= len(g[slot])
        total += n
    return total
